"""street2gis:segment_sidewalks — per-frame walkable masks (sidewalk,
crosswalk) of a session's cameras and LiDAR, fused into sidewalk polygons and
a coverage raster (algorithms/sidewalks)."""
from qgis.core import (QgsProcessing, QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterEnum, QgsProcessingParameterFile, QgsProcessingParameterNumber,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterFolderDestination,
                       QgsProcessingParameterRasterDestination, QgsProcessingParameterRasterLayer,
                       QgsProcessingParameterVectorDestination)

from .base import Street2GisAlgorithm
from .layer_inputs import parameter_as_session, session_parameter
from .styled_outputs import style_on_completion

SENSORS = ("all", "stereo", "camera", "lidar")
DEPTHS = ("ground", "mono", "stereo", "lidar")


class SegmentSidewalksAlgorithm(Street2GisAlgorithm):
    NAME = "segment_sidewalks"
    DISPLAY_NAME = "Segment sidewalks"
    GROUP = "Street2GIS"
    GROUP_ID = "street2gis"
    REQUIRES = (("onnxruntime", "onnxruntime"), ("cv2", "opencv-python-headless"), ("rasterio", "rasterio"))
    ADVANCED = ("MODEL_CAMERA", "MODEL_STEREO", "MODEL_LIDAR", "MAX_FRAMES")
    HELP = (
        "Finds the walkable surfaces (sidewalks and crosswalks) in every frame of a session and maps them.<br>"
        "<b>INPUT</b>: a session GeoPackage (Import recording, then Sync streams), or any of its layers "
        "loaded in the project. <b>SENSOR</b>: the stereo camera's left image, the wide camera, the "
        "LiDAR's reflectivity + range image, or all of them.<br>"
        "<b>DEPTH_SOURCE</b> places a camera's mask on the map: ground = the flat ground under the level "
        "camera (walkable surfaces are ground), mono = the monocular depth model, stereo = SGBM on the pair, "
        "lidar = the scan through the LiDAR-camera calibration (stereo and lidar: the stereo camera only). "
        "The LiDAR's mask always uses the scan's own points.<br>"
        "<b>ORTHOPHOTO</b> (optional): an orthophoto of the area (any RGB or grey raster with a CRS, e.g. the one "
        "you give Street2GIS). GNSS positions wander by about a metre, and every frame's mask moves with "
        "them; with an orthophoto each stretch of the ride (30 s) is shifted, by up to 3 m in 0.25 m steps, to "
        "where its walkable cells agree best with the orthophoto's colours (mutual information: no training, "
        "any season, robust to parts of the photo that are out of date), the shifts smoothed over time, and "
        "only where the best shift stands out clearly; elsewhere the whole ride's shift, or none. The shifts "
        "applied are in the log and the REPORT. Without it the GNSS positions are used as they are.<br>"
        "<b>OUTPUT</b>: walkable polygons fused over the frames (a cell is walkable where at least half the "
        "frames that saw it say so). <b>OUTPUT_COVERAGE</b> (optional): band 1 = frames that saw each cell, "
        "band 2 = their walkable share (%). <b>OUTPUT_MASKS</b> (optional; default "
        "<i>&lt;session&gt;_sidewalks</i> beside the session): one PNG per frame and sensor, listed in the "
        "session's <i>sidewalk_masks_&lt;sensor&gt;</i> layer.<br>"
        "<b>REPORT</b> (optional): HTML and JSON; on a simulated session the per-frame Dice, "
        "frequency-weighted accuracy and mean IoU against the world's truth, and the polygons' IoU with the "
        "reference sidewalks within 15 m of the route.<br>"
        "<b>MODEL_*</b> (Advanced): your own ONNX mask model per sensor with the Street2GIS contract (task "
        "sidewalk_segmentation, docs/sidewalks.md); empty: the shipped ones, trained on simulated worlds. "
        "<b>MAX_FRAMES</b> (Advanced): at most this many frames per sensor, evenly spread over the ride "
        "(0: every frame).")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(session_parameter())
        for name, label, options, default in (("SENSOR", "Sensor", SENSORS, "all"),
                                              ("DEPTH_SOURCE", "Depth of the camera masks", DEPTHS, "ground")):
            enum = QgsProcessingParameterEnum(name, label, options=list(options), defaultValue=default)
            enum.setUsesStaticStrings(True)
            self.addParameter(enum)
        self.addParameter(QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto to register the frames to",
                                                            optional=True))
        self.addParameter(QgsProcessingParameterVectorDestination("OUTPUT", "Sidewalk polygons",
                                                                  QgsProcessing.TypeVectorPolygon))
        self.addParameter(QgsProcessingParameterRasterDestination("OUTPUT_COVERAGE", "Coverage raster",
                                                                  optional=True, createByDefault=False))
        self.addParameter(QgsProcessingParameterFolderDestination("OUTPUT_MASKS", "Mask folder", optional=True,
                                                                  createByDefault=False))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report (HTML)", "HTML (*.html)",
                                                                optional=True, createByDefault=False))
        for sensor in ("CAMERA", "STEREO", "LIDAR"):
            self.addParameter(QgsProcessingParameterFile(f"MODEL_{sensor}", f"{sensor.title()} mask model (ONNX)",
                                                         extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterNumber("MAX_FRAMES", "At most this many frames per sensor (0: all)",
                                                       QgsProcessingParameterNumber.Integer, 0, minValue=0))
        self.addOutput(QgsProcessingOutputNumber("POLYGONS", "Number of polygons"))
        self.addOutput(QgsProcessingOutputNumber("FRAMES", "Frames masked"))

    def execute(self, parameters, context, progress, feedback):
        from pathlib import Path

        from ..algorithms.sidewalks.pipeline import segment_sidewalks
        from ..algorithms.simulation.sidewalk_truth import SimulatedTruth
        session = parameter_as_session(self, parameters, "INPUT", context)
        out = self.parameterAsOutputLayer(parameters, "OUTPUT", context).split("|")[0]
        if not out.lower().endswith(".gpkg"):
            raise QgsProcessingException("OUTPUT must be a GeoPackage (.gpkg).")
        coverage = self.parameterAsOutputLayer(parameters, "OUTPUT_COVERAGE", context) or None
        masks = self.parameterAsString(parameters, "OUTPUT_MASKS", context) or None
        if masks == "TEMPORARY_OUTPUT":
            masks = None
        models = {s: self.parameterAsFile(parameters, f"MODEL_{s.upper()}", context) or None
                  for s in ("camera", "stereo", "lidar")}
        truth = SimulatedTruth.of(session) if session and Path(session).is_file() else None
        ortho = self.parameterAsRasterLayer(parameters, "ORTHOPHOTO", context)
        if parameters.get("ORTHOPHOTO") and ortho is None:
            raise QgsProcessingException("ORTHOPHOTO is not a raster layer.")
        result = segment_sidewalks(
            session,
            sensor=self.parameterAsEnumString(parameters, "SENSOR", context) or "all",
            depth_source=self.parameterAsEnumString(parameters, "DEPTH_SOURCE", context) or "ground",
            output=out, coverage=coverage, masks=masks,
            report=self.parameterAsFileOutput(parameters, "REPORT", context) or None,
            models={k: v for k, v in models.items() if v}, truth=truth,
            max_frames=self.parameterAsInt(parameters, "MAX_FRAMES", context) or None,
            orthophoto=ortho.source() if ortho is not None else None, progress=progress)
        for line in result.log:
            feedback.pushInfo(line)
        results = {"OUTPUT": out, "POLYGONS": result.n_polygons, "OUTPUT_MASKS": result.masks,
                   "FRAMES": sum(len(r.frames) for r in result.runs)}
        if coverage:
            results["OUTPUT_COVERAGE"] = coverage
        if result.report:
            results["REPORT"] = result.report
        style_on_completion(context, self.parameterAsOutputLayer(parameters, "OUTPUT", context))
        return results
