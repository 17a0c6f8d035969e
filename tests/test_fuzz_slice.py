"""A few seconds of ``make fuzz`` (scripts/fuzz.py) in ``make test``: every
reader, a handful of seeded mutated inputs each; no exception other than the
project's UserError, no hang, no position off the Earth, no time going back."""
import importlib.util

from .conftest import ROOT

_spec = importlib.util.spec_from_file_location("fuzz", ROOT / "scripts" / "fuzz.py")
fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzz)


def test_fuzz_slice_of_every_reader():
    lines = []
    results = fuzz.fuzz(fuzz.TARGETS, cases=12, seed=1717, out=lines.append)
    # the readers seeded by shared/data/real only are skipped without it
    assert {"ubx", "nmea", "gpx", "datapoints", "witmotion", "pcd", "wav", "index_csv", "session"} <= set(results)
    assert fuzz.failed(results) == 0, "\n".join(lines)
