"""Layers in: whatever a user or a model hands an algorithm where a layer is
meant, turned into what the core understands — a file path and, for
multi-layer files (GeoPackage), a layer name.

Accepted forms (tests/test_desktop_layers.py): a plain path; an OGR/GDAL URI
``file.gpkg|layername=frames_stereo`` (or ``|layerid=N``); a layer id or name
of the context's project; a QgsMapLayer object; a
QgsProcessingFeatureSourceDefinition or QgsProperty wrapping one of those
(what the toolbox sends for "selected features only" or a model input).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from qgis.core import (QgsMapLayer, QgsProcessing, QgsProcessingFeatureSourceDefinition,
                       QgsProcessingParameterVectorLayer, QgsProcessingUtils, QgsProperty, QgsProviderRegistry)

from ..algorithms.progress import UserError


@dataclass(frozen=True)
class LayerSource:
    path: str                 # the file (GeoPackage, Shapefile, GeoTIFF, ...)
    layer_name: str | None    # the layer inside it, None for single-layer files

    def uri(self) -> str:
        return f"{self.path}|layername={self.layer_name}" if self.layer_name else self.path


def _plain(value):
    """The string or layer inside Processing's wrappers."""
    if isinstance(value, QgsProcessingFeatureSourceDefinition):
        value = value.source
    if isinstance(value, QgsProperty):
        value = value.staticValue()
    return value


def decode_source(source: str, provider: str = "ogr") -> LayerSource:
    """Split a provider source string into path and layer name."""
    parts = QgsProviderRegistry.instance().decodeUri(provider, source)
    path = parts.get("path") or source.split("|")[0]
    name = parts.get("layerName") or None
    if name is None and parts.get("layerId") not in (None, ""):
        name = _layer_name_by_index(path, int(parts["layerId"]))
    return LayerSource(path, name)


def _layer_name_by_index(path, index):
    from osgeo import ogr
    ds = ogr.Open(path)
    layer = ds.GetLayerByIndex(index) if ds is not None else None
    return layer.GetName() if layer is not None else None


def layer_source(value, context, provider: str = "ogr") -> LayerSource | None:
    """A LayerSource for any accepted form, or None for an empty value."""
    value = _plain(value)
    if value in (None, ""):
        return None
    if isinstance(value, QgsMapLayer):
        return decode_source(value.source(), value.providerType())
    text = str(value)
    if os.path.exists(text):
        return LayerSource(text, None)
    if "|" in text and os.path.exists(text.split("|")[0]):
        return decode_source(text, provider)
    layer = QgsProcessingUtils.mapLayerFromString(text, context)  # layer id or name in the project
    if layer is None:
        raise UserError(f"{text!r} is neither a file nor a layer of the project.")
    return decode_source(layer.source(), layer.providerType())


def parameter_as_layer_source(algorithm, parameters, name, context, provider: str = "ogr",
                              whole_file: bool = False) -> LayerSource | None:
    """Read parameter ``name`` as a LayerSource. Layer parameters (vector, raster,
    map layer, feature source) are resolved by QGIS first (ids, URIs, objects,
    model inputs); file and string parameters go through ``layer_source``.
    ``whole_file``: a plain path to an existing file stands for the whole file
    (every layer of a GeoPackage), not for the one layer QGIS would open of it."""
    definition = algorithm.parameterDefinition(name)
    value = parameters.get(name)
    if value in (None, "") and definition is not None:
        value = definition.defaultValue()
    if value in (None, ""):
        return None
    if whole_file and isinstance(_plain(value), str) and os.path.isfile(_plain(value)):
        return LayerSource(_plain(value), None)
    kind = definition.type() if definition is not None else ""
    if kind in ("vector", "source", "layer", "raster"):
        layer = (algorithm.parameterAsRasterLayer(parameters, name, context) if kind == "raster" else
                 algorithm.parameterAsVectorLayer(parameters, name, context) if kind in ("vector", "source") else
                 algorithm.parameterAsLayer(parameters, name, context))
        if layer is not None:
            return decode_source(layer.source(), layer.providerType())
    return layer_source(value, context, provider)


def session_and_stream(source: LayerSource):
    """(session GeoPackage, frame stream or None) from a session file or one
    of its ``frames_<stream>`` layers."""
    from ..algorithms.session import FRAMES_PREFIX
    stream = None
    if source.layer_name and source.layer_name.startswith(FRAMES_PREFIX):
        stream = source.layer_name[len(FRAMES_PREFIX):]
    return source.path, stream


def session_parameter(name="INPUT", description="Session (GeoPackage, or one of its layers)", optional=False):
    """A session input: the dialog lists the project's layers (any layer of a session
    stands for its GeoPackage, so the one a user has loaded can be picked) and still
    browses to a file; scripts and models pass a path, a URI, a layer id or a layer."""
    return QgsProcessingParameterVectorLayer(name, description, [QgsProcessing.TypeVector], optional=optional)


def parameter_as_session(algorithm, parameters, name, context) -> str | None:
    """The session GeoPackage a ``session_parameter`` names, or None when it is empty."""
    source = parameter_as_layer_source(algorithm, parameters, name, context)
    if source is None:
        return None
    if not source.path.lower().endswith(".gpkg"):
        raise UserError(f"{name}: {source.path} is not a session GeoPackage (.gpkg). Make one from a "
                        "recording with Import recording, or pick a layer of a session.")
    return source.path
