"""The plugin in the real desktop QGIS (the `qgis` program under Xvfb, Debian's
Python, no PYTHONPATH from the project, a fresh profile with the plugin linked
and enabled as `make setup` does): it loads with no error in the message log,
finds its packages in the checkout's .venv, runs street_to_gis through
processing.run, and its panel, sync review, calibration review and install
dialog work. tests/desktop_driver.py does the clicking inside QGIS; this file
prepares the session and checks what it recorded. Screenshots go to a
temporary folder, or to $STREET2GIS_SCREENSHOTS (e.g. docs/) when set."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from .conftest import ROOT
from .sim_cache import simulated

FAKE_PIP = """#!/bin/sh
# stands in for `python -m pip install --target DIR ...`: prints like pip, writes a package
while [ $# -gt 0 ]; do [ "$1" = "--target" ] && target="$2"; shift; done
echo "Collecting pyubx2==1.4.0"; sleep 0.2; echo "Installing collected packages: pyubx2"
mkdir -p "$target/pyubx2" && touch "$target/pyubx2/__init__.py"; echo "Successfully installed pyubx2-1.4.0"
"""

pytestmark = pytest.mark.skipif(not (shutil.which("xvfb-run") and shutil.which("qgis")),
                                reason="needs xvfb-run and qgis (make setup installs them)")


@pytest.fixture(scope="module")
def desktop(tmp_path_factory):
    from street2gis.algorithms.io.recording_reader import import_recording
    from street2gis.algorithms.sync import sync_streams
    work = tmp_path_factory.mktemp("desktop")
    root = simulated(1)
    session = work / "session.gpkg"
    import_recording(str(root / "recording"), str(session))
    sync_streams(str(session))
    profile = work / "profiles" / "default"
    (profile / "python" / "plugins").mkdir(parents=True)
    (profile / "python" / "plugins" / "street2gis").symlink_to(ROOT)
    (profile / "QGIS").mkdir()
    (profile / "QGIS" / "QGIS3.ini").write_text("[PythonPlugins]\nstreet2gis=true\n")
    fake_root = work / "fake_plugin"
    fake_root.mkdir()
    shutil.copy(ROOT / "requirements.txt", fake_root)
    shutil.copy(ROOT / "constraints.txt", fake_root)
    fake_python = work / "fake_python"
    fake_python.write_text(FAKE_PIP)
    fake_python.chmod(0o755)
    screenshots = os.environ.get("STREET2GIS_SCREENSHOTS") or str(work / "screenshots")
    os.makedirs(screenshots, exist_ok=True)
    (work / "out").mkdir()
    config = {"session": str(session), "recording": str(root / "recording"),
              "orthophoto": str(root / "world" / "orthophoto.tif"), "out": str(work / "out"), "frame": 13,
              "screenshots": os.path.abspath(screenshots), "results": str(work / "results.json"),
              "messages": str(work / "messages.jsonl"), "fake_python": str(fake_python),
              "fake_plugin_root": str(fake_root)}
    (work / "config.json").write_text(json.dumps(config))
    startup = work / "startup.py"  # PYQGIS_STARTUP runs before plugins load: every message is caught
    startup.write_text(
        "import json\nfrom qgis.core import QgsApplication\n"
        f"_log = open({config['messages']!r}, 'a')\n"
        "def _message(text, tag, level):\n"
        "    _log.write(json.dumps({'tag': tag, 'level': int(level), 'text': text}) + '\\n'); _log.flush()\n"
        "QgsApplication.messageLog().messageReceived.connect(_message)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "QGIS_PLUGINPATH", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    env.update(S2G_DESKTOP_CONFIG=str(work / "config.json"), PYQGIS_STARTUP=str(startup),
               XDG_RUNTIME_DIR=str(work / "xdg"), QT_QPA_PLATFORM="xcb")
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1600x1000x24", "qgis", "--profiles-path", str(work),
                           "--nologo", "--noversioncheck",
                           "--code", str(ROOT / "tests" / "desktop_driver.py")],
                          env=env, capture_output=True, text=True, timeout=240)
    assert (work / "results.json").is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((work / "results.json").read_text())
    results["session"] = str(session)
    return results


def _step(desktop, name):
    step = desktop["steps"][name]
    assert step["ok"], step.get("error")
    return step


def test_plugin_loads_without_errors_and_without_pythonpath(desktop):
    env = _step(desktop, "environment")
    assert env["plugin_loaded"] and env["pythonpath"] == ""
    assert env["python"].split(".")[:2] == [str(n) for n in sys.version_info[:2]]
    assert env["cv2_file"].startswith(str(ROOT / ".venv")), env["cv2_file"]   # found by plugin/dependencies.py
    errors = [m for m in desktop["messages"] if m["level"] >= 2
              and (m["tag"] in ("Python error", "Plugins", "Street2GIS") or "street2gis" in m["text"].lower())]
    assert not errors, errors


def test_street_to_gis_runs_inside_the_desktop(desktop):
    step = _step(desktop, "street_to_gis")
    assert step["frames"] >= 1
    assert os.path.isfile(step["classes"]) and os.path.isfile(step["polygons"])


def test_panel_opens_a_session_styled_and_shows_a_frame(desktop):
    panel = _step(desktop, "panel")
    assert {"trajectory", "trajectory (line)", "frames_stereo", "frames_camera"} <= set(panel["layers"])
    assert {"trajectory", "frames_stereo"} <= set(panel["temporal"])
    viewer = _step(desktop, "frame_viewer")
    assert viewer["frame"] == 13 and viewer["selected"] == 1 and viewer["lidar_shown"], viewer["label"]   # after the calibration was saved
    assert os.path.getsize(viewer["screenshot"]) > 20_000


def test_sync_review_steps_with_arrow_keys_and_saves(desktop):
    step = _step(desktop, "sync_review")
    assert step["index"] == 3 and step["offset_change_ns"] == step["period_ns"]
    assert step["saved_method"] == "reviewed in the Street2GIS desktop"
    assert step["saved_offset_ns"] == step["start_offset_ns"]
    from street2gis.algorithms.session import read_layer
    sync = read_layer(desktop["session"], "sync")
    assert (sync["stream"] == "camera").sum() > 0


def test_calibration_review_sliders_change_rms_and_save(desktop):
    step = _step(desktop, "calibration_review")
    assert step["moved_rms"] > 2 * step["base_rms"] and "RMS" in step["moved_label"]   # 1.5° of yaw shows
    assert step["saved_reviewed"] and step["saved_rms"] > step["base_rms"]


def test_polygons_and_sidewalk_network_load_styled_in_the_map_crs(desktop):
    step = _step(desktop, "mapped_layers")
    assert step["network_renderer"] == "categorizedSymbol" and step["polygons_renderer"] == "categorizedSymbol"
    assert step["network_features"] > 0 and step["network_crs"] == step["project_crs"]
    assert {"width_m", "length_m", "from_node", "to_node"} <= set(step["network_fields"])
    assert step["network_above_polygons"]      # loaded first (its path sorts first), still drawn on top
    assert os.path.getsize(step["screenshot"]) > 20_000


def test_segment_sidewalks_dialog_opens_with_its_parameters(desktop):
    step = _step(desktop, "segment_sidewalks_dialog")
    assert {"INPUT", "SENSOR", "DEPTH_SOURCE", "OUTPUT", "OUTPUT_COVERAGE", "REPORT"} <= set(step["parameters"])
    assert step["help_chars"] > 300 and os.path.getsize(step["screenshot"]) > 10_000


def test_localize_images_dialog_shows_multi_frame_on_by_default(desktop):
    step = _step(desktop, "localize_images_dialog")
    assert step["advanced_groups"] >= 1 and step["multi_frame_widget"] == "QCheckBox"
    assert step["multi_frame_checked"] is True and step["multi_frame_visible"] is True
    assert step["help_mentions_multi_frame"] and os.path.getsize(step["screenshot"]) > 10_000


def test_sync_streams_dialog_offers_a_loaded_session_layer(desktop):
    step = _step(desktop, "sync_streams_dialog")
    assert any("frames_stereo (session)" in name for name in step["offered"]), step["offered"]
    assert step["picked_session"] == desktop["session"]
    assert os.path.getsize(step["screenshot"]) > 10_000
    # the receiver's known latency: an advanced field, empty by default (then it is estimated)
    assert step["latency_field"] and step["latency_advanced"] and step["latency_value"] in (None, "")


def test_evaluate_gis_dialog_scores_a_picked_layer(desktop):
    step = _step(desktop, "evaluate_gis_dialog")
    assert any(name.startswith("building (reference)") for name in step["offered"]["REFERENCE"]), step["offered"]
    assert any(name.startswith(step["polygons_name"]) for name in step["offered"]["GENERATED"]), step["offered"]
    assert os.path.getsize(step["screenshot"]) > 10_000
    # the picked layer alone is the reference: the buildings score, the roads (not in it) do not
    assert step["building_iou"] is not None and step["building_iou"] > 0.5, step
    assert (step["road_iou"] or 0.0) < 0.05, step


def test_install_dialog_installs_only_on_consent(desktop):
    step = _step(desktop, "dependency_dialog")
    assert not step["target_existed_before_click"]
    assert step["succeeded"] and step["installed"] == ["pyubx2"]
    assert "--target" in step["log"] and "constraints.txt" in step["log"] and "pyubx2==1.4.0" in step["log"]
    assert step["system"] == ["rasterio"]
    assert not step["no_pip_install_enabled"] and "cannot be done from here" in step["no_pip_text"]
