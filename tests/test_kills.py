"""Issue #17: kills leave nothing behind. ``simulate_recording``,
``import_recording`` and ``street_to_gis`` run in a child process that is
stopped by SIGTERM or SIGKILL at several phases (the child holds still at a
given progress fraction, so the kill lands inside that phase, with its
temporary files open); the next run of the same algorithm into the same
folder must succeed and leave no hidden temporary file."""
import os
import signal
import subprocess
import sys
import time

import pytest

from street2gis.algorithms.atomic import STALE_RE

from .conftest import ROOT

CHILD = r"""
import os, sys, time
sys.path.insert(0, sys.argv[1])
from street2gis.algorithms.atomic import cancel_on_signals
from street2gis.algorithms.progress import Cancelled, Progress
step, out, hold_at = sys.argv[2], sys.argv[3], float(sys.argv[4])
held = []

def on_progress(fraction, message):
    if fraction >= hold_at and not held:
        held.append(fraction)
        print(f"HOLD {fraction:.3f} {message}", flush=True)
        time.sleep(30)          # the parent kills us here, inside this phase

progress = Progress(on_progress)
try:
    with cancel_on_signals(progress) as progress:
        if step == "simulate":
            from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
            simulate_recording(out, SimulationOptions(seed=3, route_length_m=12.0, lidar_columns=256,
                                                      lidar_beams=16, stereo_size=(96, 96),
                                                      camera_size=(128, 96), audio_rate=16000,
                                                      camera_audio_rate=16000), progress=progress)
        elif step == "import":
            from street2gis.algorithms.io.recording_reader import import_recording
            import_recording(sys.argv[5], os.path.join(out, "session.gpkg"), progress=progress)
        else:
            from street2gis.algorithms.street2gis.frames import frames_from_session
            from street2gis.algorithms.street2gis.pipeline import street_to_gis
            street_to_gis(frames_from_session(sys.argv[5]), sys.argv[6], os.path.join(out, "classes.tif"),
                          os.path.join(out, "elevation.tif"), os.path.join(out, "polygons.gpkg"),
                          radius_m=30, memory_mb=0.1, frame_spacing_m=10.0, progress=progress)
except Cancelled:
    print("CANCELLED", flush=True)
    sys.exit(3)
print("DONE", flush=True)
"""


def _run(step, out, hold_at=2.0, sig=None, *extra):
    """Run ``step`` into ``out``; with ``sig``, kill it once it holds at ``hold_at``.
    Returns (exit code, what the child printed)."""
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(ROOT / ".build" / "pkg"), step, str(out),
                              str(hold_at), *map(str, extra)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines = []
    try:
        for line in child.stdout:
            lines.append(line.strip())
            if sig is not None and line.startswith("HOLD"):
                time.sleep(0.2)
                child.send_signal(sig)
                break
        rest, _ = child.communicate(timeout=120)
        lines += rest.split()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return child.returncode, " ".join(lines)


def _hidden(folder):
    """Hidden temporary entries anywhere under ``folder``."""
    found = []
    for dirpath, dirnames, filenames in os.walk(folder):
        found += [os.path.join(dirpath, n) for n in dirnames + filenames
                  if STALE_RE.match(n) or n.startswith(".street2gis-") or ".tmp" in n]
    return found


def _killed_then_clean(step, out, phases, *extra):
    left_by_kills = []
    for hold_at, sig in phases:
        code, said = _run(step, out, hold_at, sig, *extra)
        assert "HOLD" in said, f"{step} finished before {hold_at}: {said[-300:]}"
        if sig == signal.SIGTERM:      # handled like cancel: its own cleanup ran
            assert code == 3 and "CANCELLED" in said, said[-300:]
            assert not _hidden(out), _hidden(out)
        else:
            assert code == -signal.SIGKILL
            left_by_kills += _hidden(out)
    code, said = _run(step, out, 2.0, None, *extra)
    assert code == 0 and "DONE" in said, said[-500:]
    assert not _hidden(out), _hidden(out)
    return left_by_kills


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("kill sim")
    left = _killed_then_clean("simulate", out, [(0.1, signal.SIGKILL), (0.5, signal.SIGTERM),
                                                (0.9, signal.SIGKILL)])
    assert left, "the SIGKILLs left no temporary file to sweep: the phases missed the writes"
    return out


def test_kills_of_simulate_recording(simulated):
    assert (simulated / "recording" / "recording.json").is_file()


def test_kills_of_import_recording(simulated, tmp_path):
    left = _killed_then_clean("import", tmp_path, [(0.75, signal.SIGKILL), (0.8, signal.SIGTERM),
                                                   (0.1, signal.SIGKILL)], simulated / "recording")
    assert any("session" in p for p in left)
    assert (tmp_path / "session.gpkg").is_file()


def test_kills_of_street_to_gis(simulated, tmp_path):
    session = tmp_path / "session" / "session.gpkg"
    session.parent.mkdir()
    assert _run("import", session.parent, 2.0, None, simulated / "recording")[0] == 0
    out = tmp_path / "out"
    out.mkdir()
    left = _killed_then_clean("street_to_gis", out, [(0.3, signal.SIGKILL), (0.86, signal.SIGKILL),
                                                     (0.86, signal.SIGTERM), (0.95, signal.SIGKILL)],
                              session, simulated / "world" / "orthophoto.tif")
    assert any("classes" in p for p in left) and any("votes" in p for p in left)
    assert (out / "classes.tif").is_file() and (out / "polygons.gpkg").is_file()
