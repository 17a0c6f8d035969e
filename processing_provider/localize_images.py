"""street2gis:localize_images — localize street images against a tile map
(street2sat: the thesis method or the improved one) and evaluate."""
from qgis.core import (QgsProcessingOutputNumber, QgsProcessingParameterBoolean, QgsProcessingParameterEnum,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterNumber, QgsProcessingParameterString)

from .base import Street2GisAlgorithm
from .styled_outputs import load_on_completion

METHODS = ["thesis", "improved"]


class LocalizeImagesAlgorithm(Street2GisAlgorithm):
    NAME = "localize_images"
    DISPLAY_NAME = "Localize images (street2sat)"
    GROUP = "Localization"
    GROUP_ID = "localization"
    REQUIRES = (("onnxruntime", "onnxruntime"), ("cv2", "opencv-python-headless"))
    ADVANCED = ("GENERATOR", "LANDMARKS", "USE_LANDMARKS", "USE_GROUND", "MULTI_FRAME", "WORKERS", "SCHEDULER")
    HELP = (
        "Estimates where each street image was taken by matching its generated satellite view against a "
        "tile map.<br><b>METHOD</b> <i>thesis</i>: landmark tile set V, normalised cross-correlation over "
        "the mosaic restricted to V, TileNumber lookup (as published). <i>improved</i>: the query "
        "image is projected onto the ground with the monocular depth model, north-up with its heading, "
        "and matched against the tile map's ground map: a descriptor shortlist of places along the mapped "
        "route, then masked normalised cross-correlation around each (the whole map is searched, no GNSS "
        "needed; <b>USE_GROUND</b> off: its generated view turned north-up is matched over the generated "
        "map), landmark agreement, multi-tile refinement; <b>SMOOTH</b> (default on) adds Viterbi smoothing "
        "along the route of a time-ordered session (frames whose candidates all miss are interpolated and "
        "flagged); a folder of loose images has no time order and is never smoothed; <b>MULTI_FRAME</b> (Advanced, default on): "
        "a session's query pools the ground projections of the frames of the last 60-odd metres of walk before it and some metres after it, placed along the "
        "walk dead-reckoned from heading and speed, a longer and more distinctive patch of street (loose images: "
        "single frames); <b>PRIOR_RADIUS</b> (m, 0 = off) "
        "restricts the search around the GNSS fix.<br>"
        "<b>INPUT</b>: session GeoPackage of a query run, or a folder of images (no heading: 8 headings "
        "are tried), or several sessions ('a.gpkg;b.gpkg', a folder of them), each localized on its own into "
        "one layer and report. <b>WORKERS</b> > 1 / <b>SCHEDULER</b>: the generated views on local Dask "
        "workers / an existing Dask cluster (docs/scaling.md).<br><b>TRUTH</b> (optional): a simulated "
        "world's truth.json or a GeoPackage with a "
        "<i>trajectory</i> layer; without it the session's GNSS is the reference.<br>"
        "<b>OUTPUT</b>: point layer with score, tile number, error_m, a flag (no landmark seen, image "
        "does not decode, ...), <i>confidence</i> (improved: the estimated probability that the point is "
        "within 10 m, calibrated on tuning worlds) and <i>ambiguous</i> (another place scores nearly as "
        "well as the best match); <b>REPORT</b>: JSON and HTML (error CDF, reliability diagram) with Haversine mean / median / "
        "std, MAE / RMSE of lat and lon in degrees and the share under 5 / 10 / 25 m.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile("INPUT", "Query session GeoPackage or image folder",
                                                     behavior=QgsProcessingParameterFile.Folder))
        self.addParameter(QgsProcessingParameterFile("TILEMAP", "Tile map", extension="gpkg"))
        enum = QgsProcessingParameterEnum("METHOD", "Method", options=METHODS, defaultValue="improved")
        enum.setUsesStaticStrings(True)
        self.addParameter(enum)
        self.addParameter(QgsProcessingParameterBoolean("SMOOTH", "Sequence smoothing of a session (improved)",
                                                        defaultValue=True))
        self.addParameter(QgsProcessingParameterBoolean("USE_LANDMARKS", "Landmark agreement (improved)",
                                                        defaultValue=True))
        self.addParameter(QgsProcessingParameterBoolean("USE_GROUND", "Match the projected ground (improved)",
                                                        defaultValue=True))
        self.addParameter(QgsProcessingParameterBoolean("MULTI_FRAME", "Multi-frame queries of a session (improved)",
                                                        defaultValue=True))
        self.addParameter(QgsProcessingParameterNumber("PRIOR_RADIUS", "GNSS prior radius, m (0 = off)",
                                                       QgsProcessingParameterNumber.Double, 0.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterFile("TRUTH", "Reference (truth.json or trajectory GeoPackage)",
                                                     optional=True))
        self.addParameter(QgsProcessingParameterFile("GENERATOR", "Generator model (default: shipped)",
                                                     extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterFile("LANDMARKS", "Landmark model (default: shipped)",
                                                     extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterNumber("WORKERS", "Worker processes (1 = in this process)",
                                                       QgsProcessingParameterNumber.Integer, 1, minValue=1))
        self.addParameter(QgsProcessingParameterString("SCHEDULER", "Dask scheduler address (optional)",
                                                       optional=True))
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT", "Localized points",
                                                                fileFilter="GeoPackage (*.gpkg)"))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report (JSON; HTML beside it)",
                                                                fileFilter="JSON (*.json)", optional=True))
        for key, label in (("MEAN_M", "Mean error (m)"), ("MEDIAN_M", "Median error (m)"),
                           ("P95_M", "95th percentile error (m)")):
            self.addOutput(QgsProcessingOutputNumber(key, label))

    def execute(self, parameters, context, progress, feedback):
        # imported here, after the base class has checked REQUIRES (onnxruntime, OpenCV)
        from ..algorithms.scaling.cluster import DaskSettings
        from ..algorithms.scaling.inputs import query_sources
        from ..algorithms.scaling.views import run_localize_images
        from ..algorithms.street2sat.localize import Options
        method = self.parameterAsEnumString(parameters, "METHOD", context) or "improved"
        # SMOOTH on: smoothing where the query is a time-ordered session (None), never for loose images
        smooth = None if self.parameterAsBool(parameters, "SMOOTH", context) else False
        options = Options(method=method, smooth=smooth,
                          use_landmarks=self.parameterAsBool(parameters, "USE_LANDMARKS", context),
                          use_ground=self.parameterAsBool(parameters, "USE_GROUND", context),
                          prior_radius_m=self.parameterAsDouble(parameters, "PRIOR_RADIUS", context),
                          **({} if self.parameterAsBool(parameters, "MULTI_FRAME", context)
                             else {"stitch_back_m": 0, "stitch_ahead_m": 0}))
        output = self.parameterAsFileOutput(parameters, "OUTPUT", context)
        report = self.parameterAsFileOutput(parameters, "REPORT", context) or None
        settings = DaskSettings(workers=self.parameterAsInt(parameters, "WORKERS", context),
                                scheduler=self.parameterAsString(parameters, "SCHEDULER", context).strip() or None)
        run = run_localize_images(source=query_sources(self.parameterAsFile(parameters, "INPUT", context)),
                                  tilemap_path=self.parameterAsFile(parameters, "TILEMAP", context),
                                  settings=settings, options=options, output=output, report=report,
                                  truth=self.parameterAsFile(parameters, "TRUTH", context) or None,
                                  generator_path=self.parameterAsFile(parameters, "GENERATOR", context) or None,
                                  landmarks_path=self.parameterAsFile(parameters, "LANDMARKS", context) or None,
                                  progress=progress)
        e = run.evaluation
        for warning in run.result.warnings:
            feedback.pushWarning(warning)

        def metres(v):
            return "n/a" if v is None else f"{v:.1f} m"
        feedback.pushInfo(f"{e.queries} queries on {run.result.tiles} tiles, reference {run.reference}: "
                          f"mean {metres(e.mean_m)}, median {metres(e.median_m)}; flags {e.flags}")
        load_on_completion(context, f"{output}|layername=localized", "localized", "OUTPUT")
        return {"OUTPUT": output, "REPORT": run.report_json or "", "MEAN_M": e.mean_m, "MEDIAN_M": e.median_m,
                "P95_M": e.p95_m}
