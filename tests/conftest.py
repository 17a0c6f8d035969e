"""Make the repository importable as the package ``street2gis`` (the name QGIS
installs it under), whatever the checkout folder is called."""
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

def _find_shared():
    """../shared next to the checkout, else $STREET2GIS_SHARED, else /work/shared."""
    for cand in (os.environ.get("STREET2GIS_SHARED"), ROOT.parent / "shared", "/work/shared"):
        if cand and (Path(cand) / "data" / "real").is_dir():
            return Path(cand)
    return None


SHARED = _find_shared()
SHARED_DATA = SHARED / "data" / "real" if SHARED else None
_pkg_dir = ROOT / ".build" / "pkg"
_link = _pkg_dir / "street2gis"
_pkg_dir.mkdir(parents=True, exist_ok=True)
if not _link.exists() or _link.resolve() != ROOT:
    # two test workers (pytest -n 2) may both get here on a fresh checkout: whoever links first wins
    try:
        if _link.is_symlink() or _link.exists():
            _link.unlink()
    except FileNotFoundError:
        pass
    try:
        os.symlink(ROOT, _link)
    except FileExistsError:
        pass
if str(_pkg_dir) not in sys.path:
    sys.path.insert(0, str(_pkg_dir))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def qgis_app():
    """A headless QgsApplication with Processing and the street2gis provider."""
    from qgis.core import QgsApplication
    sys.path.insert(0, "/usr/share/qgis/python/plugins")
    app = QgsApplication.instance() or QgsApplication([], False)
    app.initQgis()
    from processing.core.Processing import Processing
    Processing.initialize()
    from street2gis.processing_provider.provider import Street2GisProvider
    registry = QgsApplication.processingRegistry()
    if registry.providerById("street2gis") is None:
        registry.addProvider(Street2GisProvider())
    yield app


def run_processing(alg_id, params):
    """Run an algorithm in-process through processing.run(), as the desktop and
    Python scripts do; a failure raises QgsProcessingException with the
    algorithm's own error message."""
    import processing
    from qgis.core import QgsProcessingContext, QgsProcessingException, QgsProcessingFeedback

    class Feedback(QgsProcessingFeedback):
        def __init__(self):
            super().__init__()
            self.errors = []

        def reportError(self, error, fatalError=False):  # noqa: N802 (QGIS API)
            self.errors.append(error)

    feedback = Feedback()
    try:
        return processing.run(alg_id, params, context=QgsProcessingContext(), feedback=feedback)
    except QgsProcessingException as err:
        raise QgsProcessingException("; ".join(feedback.errors) or str(err)) from err


QGIS_PROCESS = ROOT / "scripts" / "qgis_process"


def qgis_process_json(*args, timeout=600):
    """Run scripts/qgis_process --json ... as a subprocess; returns (rc, parsed JSON or None, stderr)."""
    import json
    import subprocess
    proc = subprocess.run([str(QGIS_PROCESS), "--json", *args], capture_output=True, text=True,
                          timeout=timeout)
    try:
        start = proc.stdout.index("{")
        data = json.loads(proc.stdout[start:])
    except ValueError:
        data = None
    return proc.returncode, data, proc.stderr + proc.stdout


@pytest.fixture(scope="session")
def world_dir(tmp_path_factory):
    """A simulated world's rasters and reference.gpkg (seed 11), written once."""
    from street2gis.algorithms.simulation import world_files
    from street2gis.algorithms.simulation.world import generate_world
    folder = tmp_path_factory.mktemp("world11")
    world_files.write_world(generate_world(11), str(folder), "summer")
    return folder


def read_band(path):
    """Band 1 of a raster and its rasterio profile."""
    import rasterio
    with rasterio.open(path) as ds:
        return ds.read(1), ds.profile


def write_like(path, data, profile, **changes):
    """Write a (rows, cols) or (bands, rows, cols) array with a profile, changed."""
    import rasterio
    prof = dict(profile)
    prof.update(changes)
    prof["dtype"] = data.dtype.name
    prof["count"] = 1 if data.ndim == 2 else data.shape[0]
    with rasterio.open(path, "w", **prof) as dst:
        dst.write(data if data.ndim == 3 else data[None])
    return str(path)
