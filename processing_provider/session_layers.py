"""A session GeoPackage as styled QGIS layers: the trajectory as a line and as
points coloured by fix quality, each ``frames_<stream>`` layer with a photo
preview in its map tip, and temporal properties on ``time_utc`` so QGIS's
Temporal Controller replays the ride. Display only: the data stay as import
and sync wrote them.
"""
from __future__ import annotations

from pathlib import Path

from qgis.core import (QgsCategorizedSymbolRenderer, QgsFeature, QgsGeometry, QgsLineSymbol, QgsMarkerSymbol,
                       QgsProject, QgsProperty, QgsRendererCategory, QgsVectorLayer, QgsVectorLayerTemporalProperties)
from qgis.PyQt.QtGui import QColor

from ..algorithms import session as S

# fix quality -> colour, from the trajectory's fix_type (u-blox: 0 none, 2 2D, 3 3D) and rtk (1 float, 2 fixed)
FIX_QUALITY = (("RTK fixed", "#1a9641"), ("RTK float", "#a6d96a"), ("3D", "#2b83ba"), ("2D", "#fdae61"),
               ("no fix", "#d7191c"))
FIX_EXPRESSION = ("CASE WHEN \"rtk\" = 2 THEN 'RTK fixed' WHEN \"rtk\" = 1 THEN 'RTK float' "
                  "WHEN \"fix_type\" >= 3 THEN '3D' WHEN \"fix_type\" = 2 THEN '2D' ELSE 'no fix' END")
STREAM_COLOURS = {"stereo": "#e7298a", "camera": "#7570b3", "lidar": "#66a61e", "images": "#d95f02"}
TIME_FIELD = "time_utc"


def set_temporal(layer: QgsVectorLayer):
    """Each feature is an instant at its ``time_utc``."""
    if layer.fields().indexOf(TIME_FIELD) < 0:
        return
    props = layer.temporalProperties()
    props.setMode(QgsVectorLayerTemporalProperties.ModeFeatureDateTimeInstantFromField)
    props.setStartField(TIME_FIELD)
    props.setIsActive(True)


def style_trajectory_points(layer: QgsVectorLayer):
    categories = []
    for label, colour in FIX_QUALITY:
        symbol = QgsMarkerSymbol.createSimple({"name": "circle", "color": colour, "size": "1.8",
                                               "outline_style": "no"})
        categories.append(QgsRendererCategory(label, symbol, label))
    layer.setRenderer(QgsCategorizedSymbolRenderer(FIX_EXPRESSION, categories))
    layer.setMapTipTemplate("[% \"time_utc\" %]<br>fix [% \"fix\" %], h_acc [% round(\"h_acc\", 2) %] m, "
                            "[% round(\"speed\", 1) %] m/s")
    set_temporal(layer)


def trajectory_line(points: QgsVectorLayer, name="trajectory (line)") -> QgsVectorLayer:
    """The fixes joined in time order, as a memory line layer."""
    features = sorted((f for f in points.getFeatures() if f.hasGeometry()), key=lambda f: f["host_time_ns"])
    line = QgsVectorLayer(f"LineString?crs={points.crs().authid()}", name, "memory")
    feature = QgsFeature()
    feature.setGeometry(QgsGeometry.fromPolylineXY([f.geometry().asPoint() for f in features]))
    line.dataProvider().addFeatures([feature])
    line.updateExtents()
    line.setRenderer(line.renderer().clone())
    line.renderer().setSymbol(QgsLineSymbol.createSimple({"line_color": "#404040", "line_width": "0.6"}))
    return line


def style_frames(layer: QgsVectorLayer, stream: str, folder: Path):
    symbol = QgsMarkerSymbol.createSimple({"name": "triangle", "color": STREAM_COLOURS.get(stream, "#1b9e77"),
                                           "size": "2.6", "angle": "0"})
    symbol.setDataDefinedAngle(QgsProperty.fromField("heading"))
    layer.renderer().setSymbol(symbol)
    if stream != "lidar":  # a photo preview; LiDAR frames are scans
        layer.setMapTipTemplate(f"<b>{stream} [% \"frame\" %]</b> [% \"time_utc\" %]<br>"
                                f"<img src=\"file://{folder.as_posix()}/[% \"file\" %]\" width=\"320\">")
    layer.setDisplayExpression("\"frame\"")
    set_temporal(layer)


def session_layers(gpkg) -> list:
    """The session's layers, styled, top of the legend first (not yet in a project)."""
    gpkg = str(gpkg)
    recording = Path(S.read_info(gpkg).get("recording") or Path(gpkg).parent)
    layers = []
    for stream in S.frame_streams(gpkg):
        layer = QgsVectorLayer(f"{gpkg}|layername={S.frames_layer(stream)}", S.frames_layer(stream), "ogr")
        style_frames(layer, stream, recording / stream)
        layers.append(layer)
    points = QgsVectorLayer(f"{gpkg}|layername={S.TRAJECTORY}", S.TRAJECTORY, "ogr")
    style_trajectory_points(points)
    layers += [points, trajectory_line(points)]
    return layers


def add_session_to_project(gpkg, project: QgsProject = None, group_name=None) -> list:
    """Add the styled session layers under one legend group; returns the layers."""
    project = project or QgsProject.instance()
    root = project.layerTreeRoot()
    group = root.insertGroup(0, group_name or Path(str(gpkg)).stem)
    layers = session_layers(gpkg)
    for layer in layers:
        project.addMapLayer(layer, False)
        group.addLayer(layer)
    return layers
