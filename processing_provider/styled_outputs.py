"""Styled layers out: what an algorithm wrote, loaded into the project after
the run with its style — a QML file beside it (the core writes one per
output) or a styling function (session layers).

Two cases:
- outputs of destination parameters, which Processing already loads when the
  user ticks "Open output file": ``style_on_completion`` sets their style;
- outputs Processing does not load by itself (a file output, a folder's
  report raster, a session GeoPackage): ``load_on_completion`` adds them.

Post-processors must outlive processAlgorithm (QGIS keeps a raw pointer), so
they are kept here until the next run replaces them.
"""
from __future__ import annotations

import os
from pathlib import Path

from qgis.core import (QgsMapLayerType, QgsProcessingContext, QgsProcessingLayerPostProcessorInterface,
                       QgsProcessingUtils, QgsWkbTypes)

_KEEP = {}
_RUNS = {}   # id(context) -> ids of the layers its post-processors have loaded, in order


class StyleOnLoad(QgsProcessingLayerPostProcessorInterface):
    """Applies a QML file or calls ``style(layer)`` when the layer is loaded."""

    def __init__(self, qml=None, style=None, run_layers=None):
        super().__init__()
        self.qml, self.style = qml, style
        self.run_layers = run_layers if run_layers is not None else []

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS API)
        if layer is None:
            return
        if self.qml and os.path.isfile(self.qml):
            layer.loadNamedStyle(self.qml)
        if self.style is not None:
            self.style(layer)
        _below_the_runs_lines_and_points(layer, self.run_layers, context.project())
        self.run_layers.append(layer.id())
        layer.triggerRepaint()


def _covers(layer) -> bool:
    return layer.type() == QgsMapLayerType.RasterLayer or (
        layer.type() == QgsMapLayerType.VectorLayer and layer.geometryType() == QgsWkbTypes.PolygonGeometry)


def _below_the_runs_lines_and_points(layer, loaded, project):
    """Processing loads a run's outputs one by one in the order of their paths, each on top of the
    legend: a polygon or raster output loaded after the run's sidewalk network or event points would
    hide them. Such a layer goes below the lowest line or point layer this run has loaded."""
    if project is None or not _covers(layer):
        return
    root = project.layerTreeRoot()
    node = root.findLayer(layer.id())
    parent = node.parent() if node is not None else None
    if parent is None:
        return
    siblings = parent.children()
    others = [project.mapLayer(i) for i in loaded]
    nodes = [root.findLayer(other.id()) for other in others if other is not None and not _covers(other)]
    marks = [siblings.index(n) for n in nodes if n is not None and n.parent() is parent]
    if not marks or siblings.index(node) > max(marks):
        return
    clone = node.clone()
    parent.insertChildNode(max(marks) + 1, clone)
    parent.removeChildNode(node)


def sidecar_qml(path: str) -> str | None:
    """The QML written beside an output (``x.tif`` -> ``x.qml``), if any."""
    qml = os.path.splitext(path.split("|")[0])[0] + ".qml"
    return qml if os.path.isfile(qml) else None


def _attach(context: QgsProcessingContext, path: str, qml, style):
    if len(_RUNS) > 32:
        _RUNS.clear()
    post = StyleOnLoad(qml=qml, style=style, run_layers=_RUNS.setdefault(id(context), []))
    _KEEP[path] = post
    context.layerToLoadOnCompletionDetails(path).setPostProcessor(post)


def style_on_completion(context: QgsProcessingContext, path: str, qml=None, style=None) -> bool:
    """Style a destination output that Processing will load; False when it will not."""
    if not context.willLoadLayerOnCompletion(path):
        return False
    _attach(context, path, qml or sidecar_qml(path), style)
    return True


def load_on_completion(context: QgsProcessingContext, path: str, name: str, output_name: str = "",
                       qml=None, style=None, vector: bool = True):
    """Load ``path`` (a file or an OGR URI) into the project after the run, styled."""
    if context.project() is None:
        return False  # qgis_process and scripts without a project: nothing to load into
    hint = QgsProcessingUtils.LayerHint.Vector if vector else QgsProcessingUtils.LayerHint.Raster
    details = QgsProcessingContext.LayerDetails(name, context.project(), output_name, hint)
    context.addLayerToLoadOnCompletion(path, details)
    _attach(context, path, qml or sidecar_qml(path), style)
    return True


def load_session_on_completion(context: QgsProcessingContext, gpkg: str, output_name: str = "OUTPUT"):
    """A session's trajectory and frame layers, each styled, after the run."""
    from ..algorithms import session as S
    from . import session_layers as L
    if context.project() is None:
        return False
    recording = S.read_info(gpkg).get("recording") or os.path.dirname(gpkg)
    load_on_completion(context, f"{gpkg}|layername={S.TRAJECTORY}", S.TRAJECTORY, output_name,
                       style=L.style_trajectory_points)
    for stream in S.frame_streams(gpkg):
        folder = Path(recording) / stream
        load_on_completion(context, f"{gpkg}|layername={S.frames_layer(stream)}", S.frames_layer(stream),
                           output_name, style=lambda layer, s=stream, f=folder: L.style_frames(layer, s, f))
    return True
