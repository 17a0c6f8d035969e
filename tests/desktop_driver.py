"""Runs INSIDE the real desktop QGIS (``qgis --code tests/desktop_driver.py``),
driven by tests/test_desktop.py: it checks what a user would do with the
plugin — Processing from the desktop, the panel, the review dialogs, the
install dialog — records the outcome in a JSON file, takes screenshots and
quits QGIS. Not a pytest module (no test functions); the configuration comes
in the JSON file named by $S2G_DESKTOP_CONFIG.
"""
import json
import os
import sys
import time
import traceback
from pathlib import Path

from qgis.core import QgsApplication, QgsProject
from qgis.PyQt.QtCore import QTimer, Qt
from qgis.PyQt.QtGui import QGuiApplication
from qgis.PyQt.QtTest import QTest
from qgis.utils import iface, plugins

CONFIG = json.load(open(os.environ["S2G_DESKTOP_CONFIG"]))
RESULTS = {"steps": {}}


def settle(seconds=0.3):
    end = time.time() + seconds
    while time.time() < end:
        QgsApplication.processEvents()
        time.sleep(0.02)


def shot(widget, name):
    settle()
    path = os.path.join(CONFIG["screenshots"], name)
    pixmap = widget.grab() if widget is not None else QGuiApplication.primaryScreen().grabWindow(0)
    pixmap.save(path)
    return path


def step(function):
    started = time.time()
    try:
        RESULTS["steps"][function.__name__] = {"ok": True, **(function() or {})}
    except Exception:  # recorded for the test to show
        RESULTS["steps"][function.__name__] = {"ok": False, "error": traceback.format_exc()}
    RESULTS["steps"][function.__name__]["seconds"] = round(time.time() - started, 2)


def environment():
    import cv2
    return {"plugin_loaded": "street2gis" in plugins, "pythonpath": os.environ.get("PYTHONPATH", ""),
            "python": sys.version.split()[0], "cv2_file": cv2.__file__}


def street_to_gis():
    import processing
    out = CONFIG["out"]
    result = processing.run("street2gis:street_to_gis", {
        "INPUT": CONFIG["session"], "ORTHOPHOTO": CONFIG["orthophoto"], "DEPTH_SOURCE": "mono",
        "RADIUS": 20, "FRAME_SPACING": 20,
        "OUTPUT_CLASSES": os.path.join(out, "classes.tif"), "OUTPUT_ELEVATION": os.path.join(out, "elevation.tif"),
        "OUTPUT_POLYGONS": os.path.join(out, "polygons.gpkg")})
    return {"frames": result["FRAMES"], "classes": result["OUTPUT_CLASSES"], "polygons": result["OUTPUT_POLYGONS"]}


def calibrate():
    import processing
    result = processing.run("street2gis:calibrate_lidar_camera", {
        "INPUT": CONFIG["recording"], "OUTPUT": os.path.join(CONFIG["out"], "extrinsics.json")})
    CONFIG["extrinsics"] = result["OUTPUT"]
    return {"rms_px": result["RMS_PX"]}


def panel():
    # the orthophoto first, as a user's basemap: the project takes its metric CRS
    ortho = iface.addRasterLayer(CONFIG["orthophoto"], "orthophoto")
    QgsProject.instance().setCrs(ortho.crs())
    settle(0.5)  # QGIS zooms to the first layer a moment later
    plugin = plugins["street2gis"]
    dock = plugin.show_panel()
    iface.mainWindow().resizeDocks([dock], [560], Qt.Horizontal)
    layers = dock.open_session(CONFIG["session"])
    RESULTS["panel"] = dock
    return {"layers": [lyr.name() for lyr in layers],
            "temporal": [lyr.name() for lyr in layers if lyr.temporalProperties().isActive()]}


def sync_review():
    from street2gis.algorithms import session_review
    dock = RESULTS["panel"]
    dialog = dock.open_sync_review()
    dialog.resize(900, 520)
    start_offset = dialog.offset_ns
    for key in (Qt.Key_Right, Qt.Key_Right, Qt.Key_Right, Qt.Key_Up):
        QTest.keyClick(dialog, key)
    after = {"index": dialog.index, "camera_index": dialog.camera_index,
             "offset_change_ns": dialog.offset_ns - start_offset, "period_ns": dialog.streams.camera_period_ns}
    QTest.keyClick(dialog, Qt.Key_Down)   # back to the estimate for the screenshot and the save
    path = shot(dialog, "desktop_sync_review.png")
    dialog.save()
    saved = session_review.camera_clock(CONFIG["session"])
    dialog.close()
    return {**after, "screenshot": path, "saved_method": saved.method, "saved_offset_ns": saved.offset_ns,
            "start_offset_ns": start_offset}


def calibration_review():
    from street2gis.algorithms import session_review
    dock = RESULTS["panel"]
    dialog = dock.open_calibration_review(extrinsics_json=CONFIG["extrinsics"])
    dialog.resize(720, 760)
    base_rms = session_review.reprojection_rms(dialog.current)
    dialog.sliders[2][0].setValue(150)     # yaw +1.5 degrees
    moved_rms = session_review.reprojection_rms(dialog.current)
    moved_text = dialog.rms_label.text()
    dialog.sliders[2][0].setValue(20)      # a small nudge kept for the save: +0.2 degrees
    path = shot(dialog, "desktop_calibration_review.png")
    dialog.save()
    saved = session_review.session_extrinsics(CONFIG["session"])
    dialog.close()
    return {"base_rms": base_rms, "moved_rms": moved_rms, "moved_label": moved_text, "screenshot": path,
            "saved_reviewed": bool(saved and saved.value.get("reviewed")), "saved_rms": saved.value.get("rms_px")}


def frame_viewer():
    dock = RESULTS["panel"]
    features = {f["frame"]: f.id() for f in dock.frames.getFeatures()}
    dock.frames.selectByIds([features[CONFIG["frame"]]])   # as a click on the map does
    settle(1.0)
    return {"frame": dock.frame, "selected": dock.frames.selectedFeatureCount(), "lidar_shown": dock.lidar_view.pixmap() is not None
            and not dock.lidar_view.pixmap().isNull(), "label": dock.frame_label.text(),
            "screenshot": shot(None, "desktop_panel.png")}


def mapped_layers():
    """The class raster turned into polygons and a sidewalk network from the toolbox, loaded as Processing
    loads them (styled from the QML beside each output), then the canvas zoomed to the network."""
    import processing
    out = CONFIG["out"]
    result = processing.runAndLoadResults("street2gis:raster_to_polygons", {
        "INPUT": os.path.join(out, "classes.tif"), "OUTPUT": os.path.join(out, "polygons_desktop.gpkg"),
        "OUTPUT_SIDEWALK_NETWORK": os.path.join(out, "network.gpkg")})
    settle(1.0)
    layers = {lyr.name(): lyr for lyr in QgsProject.instance().mapLayers().values()}
    network = next(lyr for lyr in layers.values() if lyr.source().split("|")[0] == result["OUTPUT_SIDEWALK_NETWORK"])
    polygons = next(lyr for lyr in layers.values() if lyr.source().split("|")[0] == result["OUTPUT"])
    for name, layer in layers.items():      # the session's points would hide the network
        if layer not in (network, polygons) and name != "orthophoto":
            QgsProject.instance().layerTreeRoot().findLayer(layer.id()).setItemVisibilityChecked(False)
    canvas = iface.mapCanvas()
    canvas.setExtent(network.extent().buffered(5))
    canvas.refresh()
    end = time.time() + 10
    settle(0.5)
    while canvas.isDrawing() and time.time() < end:
        settle(0.1)
    return {"network_renderer": network.renderer().type(), "polygons_renderer": polygons.renderer().type(),
            "network_features": network.featureCount(), "network_crs": network.crs().authid(),
            "project_crs": QgsProject.instance().crs().authid(),
            "network_fields": [f.name() for f in network.fields()],
            "network_above_polygons": QgsProject.instance().layerTreeRoot().layerOrder().index(network)
            < QgsProject.instance().layerTreeRoot().layerOrder().index(polygons),
            "screenshot": shot(None, "desktop_sidewalk_network.png")}


def segment_sidewalks_dialog():
    """The algorithm's dialog as the toolbox opens it, for the screenshot and its parameters."""
    import processing
    dialog = processing.createAlgorithmDialog("street2gis:segment_sidewalks", {"INPUT": CONFIG["session"]})
    dialog.show()
    dialog.resize(900, 700)
    path = shot(dialog, "desktop_segment_sidewalks_dialog.png")
    algorithm = dialog.algorithm()
    names = [p.name() for p in algorithm.parameterDefinitions()]
    help_text = algorithm.shortHelpString()
    dialog.close()
    return {"parameters": names, "help_chars": len(help_text), "screenshot": path}


def localize_images_dialog():
    """The street2sat dialog with its Advanced group opened: MULTI_FRAME is a checkbox, on by default."""
    import processing
    from qgis.gui import QgsCollapsibleGroupBoxBasic
    from qgis.PyQt import sip
    from qgis.PyQt.QtWidgets import QCheckBox, QGroupBox
    dialog = processing.createAlgorithmDialog("street2gis:localize_images", {"INPUT": CONFIG["session"]})
    dialog.show()
    dialog.resize(900, 900)
    advanced = [g for g in dialog.findChildren(QGroupBox) if "Advanced" in g.title()]
    for group in advanced:       # a QgsCollapsibleGroupBox (sip sees a QGroupBox), collapsed as the dialog opens
        sip.cast(group, QgsCollapsibleGroupBoxBasic).setCollapsed(False)
    settle()
    panel = dialog.mainWidget()
    wrapper = panel.wrappers.get("MULTI_FRAME")
    box = wrapper.wrappedWidget() if wrapper is not None else None
    path = shot(dialog, "desktop_localize_images_dialog.png")
    out = {"advanced_groups": len(advanced), "multi_frame_widget": type(box).__name__ if box is not None else None,
           "multi_frame_checked": bool(box.isChecked()) if isinstance(box, QCheckBox) else None,
           "multi_frame_visible": bool(box.isVisible()) if box is not None else False,
           "multi_frame_label": wrapper.parameterDefinition().description() if wrapper is not None else None,
           "help_mentions_multi_frame": "MULTI_FRAME" in dialog.algorithm().shortHelpString(), "screenshot": path}
    dialog.close()
    return out


def sync_streams_dialog():
    """A session step's INPUT lists the project's layers: a session layer the user loaded is offered,
    and picking it names the session GeoPackage."""
    import processing
    from qgis.core import QgsProcessingContext, QgsVectorLayer
    from street2gis.processing_provider.layer_inputs import parameter_as_session
    layer = QgsVectorLayer(f"{CONFIG['session']}|layername=frames_stereo", "frames_stereo (session)", "ogr")
    QgsProject.instance().addMapLayer(layer)
    dialog = processing.createAlgorithmDialog("street2gis:sync_streams")
    dialog.show()
    dialog.resize(900, 700)
    wrapper = dialog.mainWidget().wrappers.get("INPUT")
    widget = wrapper.wrappedWidget()     # a QgsProcessingMapLayerComboBox around a layer combo box
    from qgis.PyQt.QtWidgets import QComboBox
    combos = [widget] if isinstance(widget, QComboBox) else widget.findChildren(QComboBox)
    names = [c.itemText(i) for c in combos for i in range(c.count())]
    for c in combos:                     # picked as a user does, from the list
        index = next((i for i in range(c.count()) if "frames_stereo (session)" in c.itemText(i)), -1)
        if index >= 0:
            c.setCurrentIndex(index)
    settle()
    value = wrapper.parameterValue()
    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    session = parameter_as_session(dialog.algorithm(), {"INPUT": value}, "INPUT", context)
    latency = dialog.mainWidget().wrappers.get("GNSS_LATENCY_MS")   # the known-latency field, left empty
    from qgis.core import QgsProcessingParameterDefinition
    latency_advanced = bool(dialog.algorithm().parameterDefinition("GNSS_LATENCY_MS").flags()
                            & QgsProcessingParameterDefinition.FlagAdvanced)
    path = shot(dialog, "desktop_sync_streams_dialog.png")
    dialog.close()
    QgsProject.instance().removeMapLayer(layer.id())
    return {"widget": type(widget).__name__, "offered": names, "picked_session": session, "screenshot": path,
            "latency_field": latency is not None, "latency_advanced": latency_advanced,
            "latency_value": None if latency is None else latency.parameterValue()}


def evaluate_gis_dialog():
    """evaluate_gis's GENERATED and REFERENCE list the project's layers: the polygons mapped_layers
    loaded and one layer of the world's reference GeoPackage the user added; run with what the
    dialog holds, the reference is that one layer (buildings), not the whole file."""
    import processing
    from qgis.core import QgsVectorLayer
    from qgis.PyQt.QtWidgets import QComboBox
    reference = os.path.join(os.path.dirname(CONFIG["orthophoto"]), "reference.gpkg")
    buildings = QgsVectorLayer(f"{reference}|layername=building", "building (reference)", "ogr")
    QgsProject.instance().addMapLayer(buildings)
    polygons = next(lyr for lyr in QgsProject.instance().mapLayers().values()
                    if lyr.source().split("|")[0].endswith("polygons_desktop.gpkg"))
    dialog = processing.createAlgorithmDialog("street2gis:evaluate_gis")
    dialog.show()
    dialog.resize(900, 700)
    offered, values = {}, {}
    for name, wanted in (("GENERATED", polygons.name()), ("REFERENCE", "building (reference)")):
        wrapper = dialog.mainWidget().wrappers.get(name)
        widget = wrapper.wrappedWidget()
        combos = [widget] if isinstance(widget, QComboBox) else widget.findChildren(QComboBox)
        offered[name] = [c.itemText(i) for c in combos for i in range(c.count())]
        for c in combos:                 # picked from the list, as a user does
            index = next((i for i in range(c.count()) if c.itemText(i).startswith(wanted)), -1)
            if index >= 0:
                c.setCurrentIndex(index)
        settle()
        values[name] = wrapper.parameterValue()
    path = shot(dialog, "desktop_evaluate_gis_dialog.png")
    dialog.close()
    result = processing.run("street2gis:evaluate_gis", {
        "GENERATED": values["GENERATED"], "REFERENCE": values["REFERENCE"], "ALIGN": False,
        "OUTPUT_FOLDER": os.path.join(CONFIG["out"], "evaluate_desktop")})
    with open(result["OUTPUT_JSON"]) as f:
        classes = json.load(f)["scores"]["classes"]
    QgsProject.instance().removeMapLayer(buildings.id())
    return {"offered": offered, "values": {k: str(v) for k, v in values.items()}, "screenshot": path,
            "polygons_name": polygons.name(),
            "building_iou": classes["building"]["iou"], "road_iou": classes["road"]["iou"]}


def dependency_dialog():
    from street2gis.plugin.dependency_dialog import DependencyDialog
    fake_root = CONFIG["fake_plugin_root"]
    dialog = DependencyDialog(["pyubx2", "rasterio"], iface.mainWindow(), python=CONFIG["fake_python"],
                              plugin_root=Path(fake_root))
    dialog.show()
    settle()
    before = os.path.exists(dialog.plan.target)
    dialog.install_button.click()
    end = time.time() + 20
    while dialog.process.state() != 0 and time.time() < end:
        settle(0.1)
    settle(0.3)
    path = shot(dialog, "desktop_dependency_dialog.png")
    dialog.close()
    no_pip = DependencyDialog(["pyubx2"], iface.mainWindow(), python="", plugin_root=Path(fake_root))
    return {"no_pip_install_enabled": no_pip.install_button.isEnabled(), "no_pip_text": no_pip.summary.text(),"target_existed_before_click": before, "succeeded": dialog.succeeded,
            "installed": sorted(os.listdir(dialog.plan.target)), "log": dialog.log.toPlainText(),
            "system": dialog.plan.system_packages, "screenshot": path}


def main():
    iface.mainWindow().setGeometry(QGuiApplication.primaryScreen().geometry())  # no window manager to maximize
    settle(1.0)
    for function in (environment, street_to_gis, calibrate, panel, sync_review, calibration_review,
                     frame_viewer, mapped_layers, segment_sidewalks_dialog, localize_images_dialog, sync_streams_dialog,
                     evaluate_gis_dialog, dependency_dialog):
        step(function)
    RESULTS.pop("panel", None)
    with open(CONFIG["messages"]) as f:
        RESULTS["messages"] = [json.loads(line) for line in f if line.strip()]
    with open(CONFIG["results"], "w") as f:
        json.dump(RESULTS, f, indent=1, default=str)
    QgsApplication.instance().exit(0)


QTimer.singleShot(500, main)
