"""`make package`: a lean plugin ZIP that installs into a fresh QGIS profile
and runs an algorithm there, headless, with no PYTHONPATH from the project
(its packages in the plugin-local deps/ folder, as the install dialog leaves
them; linked here from .venv instead of downloaded)."""
import configparser
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from .conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
import package  # noqa: E402  (scripts/package.py)


@pytest.fixture(scope="module")
def plugin_zip(tmp_path_factory):
    return package.build(tmp_path_factory.mktemp("dist"))


def test_zip_is_lean_and_complete(plugin_zip):
    names = zipfile.ZipFile(plugin_zip).namelist()
    assert all(n.startswith("street2gis/") for n in names)
    rel = {n[len("street2gis/"):] for n in names}
    for needed in ("__init__.py", "metadata.txt", "LICENSE", "icon.svg", "constraints.txt", "requirements.txt",
                   "plugin/street2gis_plugin.py", "processing_provider/provider.py",
                   "algorithms/street2gis/pipeline.py", "models/street_depth.onnx", "docs/session-format.md"):
        assert needed in rel, needed
    for left_out in ("tests/", "bench/", "scripts/", ".venv/", ".build/", "__pycache__"):
        assert not any(left_out in n for n in rel), left_out
    # Fine-tuning runs in the toolbox (train_street_to_gis, train_depth, train_street2sat): its code
    # and the trainers it shares with `make train` ship; trainers only `make train` runs do not.
    assert "models/fine_tune.py" in rel and "models/train_cross_view.py" in rel
    assert "models/train_landmarks.py" not in rel and "models/train_audio_events.py" not in rel, \
        "make-train-only code shipped"
    assert "GNU GENERAL PUBLIC LICENSE" in (ROOT / "LICENSE").read_text()


def test_metadata_has_changelog_license_and_one_place_for_placeholders():
    meta = configparser.ConfigParser(interpolation=None)
    meta.read(ROOT / "metadata.txt")
    general = meta["general"]
    assert general["license"] == "GPL-2.0-or-later"
    assert general["version"] in general["changelog"]
    text = (ROOT / "metadata.txt").read_text().splitlines()
    at = [i for i, line in enumerate(text) if package.PLACEHOLDER in line]
    assert at == list(range(at[0], at[0] + len(at))), "placeholder addresses not gathered together"
    assert set(package.placeholders()) == {"email", "homepage", "repository", "tracker"}


def test_zip_installs_into_a_fresh_profile_and_runs(plugin_zip, tmp_path):
    import numpy as np
    import rasterio
    from rasterio.transform import from_origin

    config = tmp_path / "config"
    plugins = config / "profiles" / "default" / "python" / "plugins"
    plugins.mkdir(parents=True)
    zipfile.ZipFile(plugin_zip).extractall(plugins)
    site = ROOT / ".venv" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    deps = plugins / "street2gis" / "deps" / f"python{sys.version_info[0]}.{sys.version_info[1]}"
    deps.mkdir(parents=True)
    for entry in site.iterdir():
        (deps / entry.name).symlink_to(entry)
    classes = np.zeros((40, 40), np.uint8)
    classes[5:20, 5:30], classes[25:38, 10:35] = 1, 3
    with rasterio.open(tmp_path / "classes.tif", "w", driver="GTiff", width=40, height=40, count=1, dtype="uint8",
                       crs="EPSG:32635", transform=from_origin(500000, 6500000, 0.5, 0.5), nodata=255) as ds:
        ds.write(classes, 1)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "QGIS_PLUGINPATH")}
    env.update(QGIS_CUSTOM_CONFIG_PATH=str(config), QT_QPA_PLATFORM="offscreen",
               XDG_RUNTIME_DIR=str(tmp_path / "xdg"))

    def qgis_process(*args):
        return subprocess.run(["/usr/bin/qgis_process.bin", *args], env=env, capture_output=True, text=True,
                              timeout=120)

    enabled = qgis_process("plugins", "enable", "street2gis")
    assert enabled.returncode == 0, enabled.stderr + enabled.stdout
    run = qgis_process("--json", "run", "street2gis:raster_to_polygons", "--",
                       f"INPUT={tmp_path / 'classes.tif'}", f"OUTPUT={tmp_path / 'polygons.gpkg'}")
    assert run.returncode == 0, run.stderr[-3000:] + run.stdout[-3000:]
    results = json.loads(run.stdout[run.stdout.index("{"):])["results"]
    assert results["POLYGONS"] == 2
    assert (tmp_path / "polygons.gpkg").is_file()
