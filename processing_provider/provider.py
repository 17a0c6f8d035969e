"""The Street2GIS Processing provider (id ``street2gis``).

Algorithms are listed explicitly. A module that fails to import (a missing
optional dependency at module level) is reported in the log and skipped, so
the provider never registers empty and the others stay usable.
"""
import importlib
import os

from qgis.core import Qgis, QgsMessageLog, QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

# (module in processing_provider, class name)
ALGORITHMS = [
    ("simulate_recording", "SimulateRecordingAlgorithm"),
    ("import_recording", "ImportRecordingAlgorithm"),
    ("sync_streams", "SyncStreamsAlgorithm"),
    ("calibrate_lidar_camera", "CalibrateLidarCameraAlgorithm"),
    ("capture", "CaptureAlgorithm"),
    ("street_to_gis", "StreetToGisAlgorithm"),
    ("raster_to_polygons", "RasterToPolygonsAlgorithm"),
    ("evaluate_gis", "EvaluateGisAlgorithm"),
    ("build_tilemap", "BuildTilemapAlgorithm"),
    ("localize_images", "LocalizeImagesAlgorithm"),
    ("detect_audio_events", "DetectAudioEventsAlgorithm"),
    ("segment_sidewalks", "SegmentSidewalksAlgorithm"),
    ("train_street_to_gis", "TrainStreetToGisAlgorithm"),
    ("train_depth", "TrainDepthAlgorithm"),
    ("train_street2sat", "TrainStreet2SatAlgorithm"),
]


class Street2GisProvider(QgsProcessingProvider):
    def id(self):
        return "street2gis"

    def name(self):
        return "Street2GIS"

    def longName(self):  # noqa: N802
        return "Street2GIS: pedestrian-centric mapping from sensor recordings"

    def icon(self):
        return QIcon(os.path.join(os.path.dirname(os.path.dirname(__file__)), "icon.svg"))

    # Output formats offered = formats written (the core writes GeoPackage or
    # Shapefile vectors and GeoTIFF rasters), so the file dialogs offer no other.
    def supportedOutputVectorLayerExtensions(self):  # noqa: N802 (QGIS API)
        return ["gpkg", "shp"]

    def supportedOutputRasterLayerExtensions(self):  # noqa: N802
        return ["tif"]

    def defaultVectorFileExtension(self, hasGeometry=True):  # noqa: N802, N803
        return "gpkg"

    def defaultRasterFileExtension(self):  # noqa: N802
        return "tif"

    def loadAlgorithms(self):  # noqa: N802
        for module_name, class_name in ALGORITHMS:
            try:
                module = importlib.import_module(f".{module_name}", __package__)
                self.addAlgorithm(getattr(module, class_name)())
            except Exception as err:  # keep the rest of the provider usable
                QgsMessageLog.logMessage(
                    f"Street2GIS: algorithm {module_name} not loaded: {err}",
                    "Street2GIS", Qgis.Warning)
