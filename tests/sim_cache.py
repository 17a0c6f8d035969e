"""Simulated recordings shared by the test files of one pytest run (each seed
is rendered once per process, into a temporary folder)."""
import atexit
import shutil
import tempfile
from pathlib import Path

_ROOT = None
_DONE = {}


def simulated(seed: int, route_length_m: float = 40.0) -> Path:
    """Folder with recording/ and world/ of ``simulate_recording`` for ``seed``."""
    global _ROOT
    key = (seed, route_length_m)
    if key not in _DONE:
        from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
        if _ROOT is None:
            _ROOT = Path(tempfile.mkdtemp(prefix="s2g-sim-"))
            atexit.register(shutil.rmtree, _ROOT, True)
        out = _ROOT / f"seed{seed}_{int(route_length_m)}"
        simulate_recording(out, SimulationOptions(seed=seed, route_length_m=route_length_m))
        _DONE[key] = out
    return _DONE[key]
