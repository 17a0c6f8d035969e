"""street2gis:street_to_gis — street frames (a session or one image) + an
orthophoto -> class GeoTIFF, elevation GeoTIFF and polygons (contract 4)."""
import os

from qgis.core import (QgsProcessing, QgsProcessingOutputNumber, QgsProcessingOutputRasterLayer, QgsProcessingParameterBoolean,
                       QgsProcessingParameterEnum, QgsProcessingParameterFile,
                       QgsProcessingParameterNumber, QgsProcessingParameterRasterDestination,
                       QgsProcessingParameterRasterLayer, QgsProcessingParameterString,
                       QgsProcessingParameterVectorDestination)

from .base import Street2GisAlgorithm
from .layer_inputs import parameter_as_layer_source, session_and_stream
from .styled_outputs import load_on_completion, style_on_completion


class StreetToGisAlgorithm(Street2GisAlgorithm):
    NAME = "street_to_gis"
    DISPLAY_NAME = "Street images to GIS layers"
    GROUP = "Street2GIS"
    GROUP_ID = "street2gis"
    REQUIRES = (("onnxruntime", "onnxruntime"), ("cv2", "opencv-python-headless"), ("rasterio", "rasterio"))
    ADVANCED = ("LATITUDE", "LONGITUDE", "HEADING", "HFOV", "DEPTH_MODEL", "CROSS_VIEW_MODEL",
                "FEATURES_MODEL", "WORKERS", "SCHEDULER")
    HELP = (
        "Maps roads, sidewalks, buildings, vegetation and crosswalks from street images and their "
        "positions (the thesis's Street2GIS). For each frame: the orthophoto tile within <b>RADIUS</b>, "
        "street depth (<b>DEPTH_SOURCE</b>: mono = monocular model, stereo = OpenCV SGBM on the pair, "
        "lidar = the matched scan through the session's LiDAR-camera calibration), the street view "
        "projected top-down, the cross-view model and the feature models; the frames are fused by "
        "per-pixel voting. <b>INPUT</b>: a session GeoPackage (frames_stereo, frames_camera or "
        "frames_images with positions and heading), several (separated by ';'; a folder of them as "
        "'folder/*.gpkg'), mapped into one map, or one image with <b>LATITUDE</b>, "
        "<b>LONGITUDE</b> and <b>HEADING</b>. <b>ORTHOPHOTO</b>: any RGB raster with a CRS (one in "
        "degrees is reprojected to its UTM zone). Outputs: class GeoTIFF (uint8 codes 0 other, "
        "1 road, 2 sidewalk, 3 building, 4 vegetation, 5 crosswalk, nodata 255) with a "
        "<i>_confidence.tif</i> band beside it (vote share, %), elevation GeoTIFF (m above street "
        "level) and polygons (GeoPackage, or Shapefile by the .shp extension; fields class, code, area_m2 "
        "and confidence, the mean vote share of the polygon's cells in %), each with a QML style. "
        "<b>OUTPUT_SIDEWALK_NETWORK</b> (optional): sidewalk and crosswalk centrelines as lines (f_type, "
        "width_m, length_m, from_node, to_node), joined where they meet (docs/gis-outputs.md). "
        "Models default to those shipped in models/; your own ONNX models are accepted when they carry "
        "the contract (docs/models.md). <b>WORKERS</b> > 1 maps the frames on that many local Dask worker "
        "processes, <b>SCHEDULER</b> (tcp://host:8786) on an existing Dask cluster; the outputs are the "
        "same as with one (docs/scaling.md).")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile("INPUT", "Session GeoPackage(s) ('a.gpkg;b.gpkg', "
                                                     "'folder/*.gpkg') or one street image"))
        self.addParameter(QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto"))
        for name, label in (("LATITUDE", "Latitude of the image (one image)"),
                            ("LONGITUDE", "Longitude of the image (one image)"),
                            ("HEADING", "Heading of the image, degrees from north (one image)")):
            self.addParameter(QgsProcessingParameterNumber(name, label, QgsProcessingParameterNumber.Double,
                                                           optional=True))
        self.addParameter(QgsProcessingParameterNumber("HFOV", "Horizontal field of view of one image (deg)",
                                                       QgsProcessingParameterNumber.Double, 90.0,
                                                       minValue=10.0, maxValue=170.0))
        self.addParameter(QgsProcessingParameterNumber("RADIUS", "Radius mapped around each frame (m)",
                                                       QgsProcessingParameterNumber.Double, 70.0,
                                                       minValue=5.0, maxValue=500.0))
        self.addParameter(QgsProcessingParameterNumber("FRAME_SPACING", "Map frames at least this far "
                                                       "apart (m; 0 = every frame)",
                                                       QgsProcessingParameterNumber.Double, 0.0, minValue=0.0))
        from ..algorithms.camera.depth import DEPTH_SOURCES
        self.addParameter(QgsProcessingParameterEnum("DEPTH_SOURCE", "Street depth", list(DEPTH_SOURCES),
                                                     defaultValue="mono", usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterBoolean("STREET_VIEW", "Use the street view "
                                                        "(off: orthophoto only)", defaultValue=True))
        for name, label in (("DEPTH_MODEL", "Monocular depth ONNX (default: shipped)"),
                            ("CROSS_VIEW_MODEL", "Cross-view segmentation ONNX (default: shipped)"),
                            ("FEATURES_MODEL", "Feature models ONNX (default: shipped)")):
            self.addParameter(QgsProcessingParameterFile(name, label, extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterRasterDestination("OUTPUT_CLASSES", "Classes"))
        self.addParameter(QgsProcessingParameterRasterDestination("OUTPUT_ELEVATION", "Elevation"))
        self.addParameter(QgsProcessingParameterVectorDestination("OUTPUT_POLYGONS", "Polygons"))
        self.addParameter(QgsProcessingParameterVectorDestination(
            "OUTPUT_SIDEWALK_NETWORK", "Sidewalk network", QgsProcessing.TypeVectorLine, optional=True,
            createByDefault=False))
        self.addParameter(QgsProcessingParameterNumber("WORKERS", "Worker processes (1 = in this process)",
                                                       QgsProcessingParameterNumber.Integer, 1, minValue=1))
        self.addParameter(QgsProcessingParameterString("SCHEDULER", "Dask scheduler address (optional)",
                                                       optional=True))
        self.addOutput(QgsProcessingOutputRasterLayer("OUTPUT_CONFIDENCE", "Confidence"))
        self.addOutput(QgsProcessingOutputNumber("FRAMES", "Frames mapped"))
        self.addOutput(QgsProcessingOutputNumber("SECONDS_PER_FRAME", "Seconds per frame"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.progress import UserError
        from ..algorithms.scaling.cluster import DaskSettings
        from ..algorithms.scaling.inputs import session_paths
        from ..algorithms.scaling.votes import run_street_to_gis
        from ..algorithms.street2gis import frames as fr
        from ..algorithms.street2gis.models import Models
        # several sessions ('a.gpkg;b.gpkg', 'folder/*.gpkg', a folder) as given; else a path, a session's
        # frames layer (file.gpkg|layername=frames_camera), a layer id or a layer object
        text = self.parameterAsString(parameters, "INPUT", context)
        several = ";" in text or "*" in text or os.path.isdir(text)
        given = None if several else parameter_as_layer_source(self, parameters, "INPUT", context)
        source = text if several else (given.path if given else "")
        layer = self.parameterAsRasterLayer(parameters, "ORTHOPHOTO", context)
        if layer is None:
            raise UserError("ORTHOPHOTO is not a raster layer.")
        depth_source = self.parameterAsEnumString(parameters, "DEPTH_SOURCE", context)
        if source.lower().endswith(".gpkg") or ";" in source or "*" in source or os.path.isdir(source):
            stream = session_and_stream(given)[1] if given is not None and given.layer_name else None
            frames = fr.frames_from_sessions(gpkgs=session_paths(source), depth_source=depth_source, stream=stream)
        else:
            value = {n: (self.parameterAsDouble(parameters, n, context)
                         if parameters.get(n) not in (None, "") else None)
                     for n in ("LATITUDE", "LONGITUDE", "HEADING")}
            frames = [fr.frame_from_image(path=source, lat=value["LATITUDE"], lon=value["LONGITUDE"],
                                          heading_deg=value["HEADING"],
                                          hfov_deg=self.parameterAsDouble(parameters, "HFOV", context))]
        models = Models(depth=self.parameterAsFile(parameters, "DEPTH_MODEL", context) or None,
                        cross_view=self.parameterAsFile(parameters, "CROSS_VIEW_MODEL", context) or None,
                        features=self.parameterAsFile(parameters, "FEATURES_MODEL", context) or None)
        outputs = {k: self.parameterAsOutputLayer(parameters, k, context)
                   for k in ("OUTPUT_CLASSES", "OUTPUT_ELEVATION", "OUTPUT_POLYGONS")}
        network = (self.parameterAsOutputLayer(parameters, "OUTPUT_SIDEWALK_NETWORK", context) or "").split("|")[0]
        if network and not network.lower().endswith((".gpkg", ".shp")):
            raise UserError("OUTPUT_SIDEWALK_NETWORK must be a GeoPackage (.gpkg) or an ESRI Shapefile (.shp).")
        settings = DaskSettings(workers=self.parameterAsInt(parameters, "WORKERS", context),
                                scheduler=self.parameterAsString(parameters, "SCHEDULER", context).strip() or None)
        result = run_street_to_gis(frames=frames, settings=settings, orthophoto=layer.source(),
                                   output_classes=outputs["OUTPUT_CLASSES"],
                                   output_elevation=outputs["OUTPUT_ELEVATION"],
                                   output_polygons=outputs["OUTPUT_POLYGONS"],
                                   output_sidewalk_network=network or None,
                                   radius_m=self.parameterAsDouble(parameters, "RADIUS", context),
                                   depth_source=depth_source, models=models,
                                   use_street=self.parameterAsBool(parameters, "STREET_VIEW", context),
                                   frame_spacing_m=self.parameterAsDouble(parameters, "FRAME_SPACING", context),
                                   progress=progress)
        for w in result.warnings:
            feedback.pushWarning(w)
        times = result.seconds_per_frame
        feedback.pushInfo(f"{result.frames_mapped} of {result.frames} frames mapped; "
                          f"per frame: " + ", ".join(f"{k} {v:.3f} s" for k, v in times.items()))
        for path in list(outputs.values()) + ([network] if network else []):
            style_on_completion(context, path)
        load_on_completion(context, result.confidence, "Confidence", "OUTPUT_CONFIDENCE", vector=False)
        return {"OUTPUT_CLASSES": result.classes, "OUTPUT_ELEVATION": result.elevation,
                "OUTPUT_POLYGONS": result.polygons or outputs["OUTPUT_POLYGONS"],
                "OUTPUT_CONFIDENCE": result.confidence, "FRAMES": result.frames_mapped,
                "OUTPUT_SIDEWALK_NETWORK": result.sidewalk_network,
                "SECONDS_PER_FRAME": sum(times.values())}
