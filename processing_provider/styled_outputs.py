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

from qgis.core import (QgsProcessingContext, QgsProcessingLayerPostProcessorInterface, QgsProcessingUtils)

_KEEP = {}


class StyleOnLoad(QgsProcessingLayerPostProcessorInterface):
    """Applies a QML file or calls ``style(layer)`` when the layer is loaded."""

    def __init__(self, qml=None, style=None):
        super().__init__()
        self.qml, self.style = qml, style

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS API)
        if layer is None:
            return
        if self.qml and os.path.isfile(self.qml):
            layer.loadNamedStyle(self.qml)
        if self.style is not None:
            self.style(layer)
        layer.triggerRepaint()


def sidecar_qml(path: str) -> str | None:
    """The QML written beside an output (``x.tif`` -> ``x.qml``), if any."""
    qml = os.path.splitext(path.split("|")[0])[0] + ".qml"
    return qml if os.path.isfile(qml) else None


def _attach(context: QgsProcessingContext, path: str, qml, style):
    post = StyleOnLoad(qml=qml, style=style)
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
