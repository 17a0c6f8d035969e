"""street2gis:train_depth — fine-tune the monocular depth model on a user's own
camera, the session's LiDAR (through its calibration) or stereo depth as the
target (models/fine_tune_depth.py)."""
from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputNumber, QgsProcessingParameterEnum,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination)

from .base import Street2GisAlgorithm
from .training_parameters import add_hold_out_and_budget, hold_out_and_budget


class TrainDepthAlgorithm(Street2GisAlgorithm):
    NAME = "train_depth"
    DISPLAY_NAME = "Fine-tune the street depth model"
    GROUP = "Training"
    GROUP_ID = "training"
    REQUIRES = (("torch", "torch"), ("onnx", "onnx"), ("onnxruntime", "onnxruntime"),
                ("cv2", "opencv-python-headless"))
    HELP = (
        "Fine-tunes the monocular depth model (street_to_gis's DEPTH_MODEL) on your own camera. "
        "<b>TARGET</b>: lidar = the session's LiDAR scans projected through its LiDAR-camera calibration (run "
        "'Calibrate LiDAR to camera' first), stereo = OpenCV SGBM depth of the stereo pair, auto = lidar when the "
        "session has a calibrated LiDAR, else stereo. <b>VALIDATION_FRACTION</b> of the <b>BLOCK_SIZE</b> (50 m) "
        "blocks holding "
        "frames is held out whole; <b>REPORT</b> gives AbsRel on those frames before and after, with the loss "
        "curves. <b>TIME_LIMIT</b> (minutes) covers reading the targets and training. Seeded; on the GPU when "
        "torch sees one. Cancel keeps nothing. See docs/fine-tuning.md.")

    def initAlgorithm(self, config=None):  # noqa: N802
        from ..models.fine_tune_depth import TARGETS
        self.addParameter(QgsProcessingParameterFile("INPUT", "Session GeoPackage(s) ('a.gpkg;b.gpkg', "
                                                     "'folder/*.gpkg')"))
        self.addParameter(QgsProcessingParameterEnum("TARGET", "Depth target", list(TARGETS), defaultValue="auto",
                                                     usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterFile("BASE_MODEL", "Depth ONNX to start from (default: shipped)",
                                                     extension="onnx", optional=True))
        add_hold_out_and_budget(self)
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT", "Fine-tuned depth model", "ONNX (*.onnx)"))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report", "HTML (*.html)"))
        self.addOutput(QgsProcessingOutputFile("REPORT_JSON", "Report figures (JSON)"))
        self.addOutput(QgsProcessingOutputNumber("ABSREL_BEFORE", "AbsRel on the held-out frames, before"))
        self.addOutput(QgsProcessingOutputNumber("ABSREL_AFTER", "AbsRel on the held-out frames, after"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.scaling.inputs import session_paths
        from ..models.fine_tune_depth import DepthFineTuneOptions, fine_tune_depth
        options = DepthFineTuneOptions(
            sessions=session_paths(self.parameterAsFile(parameters, "INPUT", context)),
            target=self.parameterAsEnumString(parameters, "TARGET", context),
            base_model=self.parameterAsFile(parameters, "BASE_MODEL", context) or "",
            **hold_out_and_budget(self, parameters, context),
            output=self.parameterAsFileOutput(parameters, "OUTPUT", context),
            report=self.parameterAsFileOutput(parameters, "REPORT", context))
        result = fine_tune_depth(options, progress=progress)
        feedback.pushInfo(f"AbsRel on the held-out frames ({result.target} depth): {result.absrel_before:.3f} "
                          f"before, {result.absrel_after:.3f} after ({result.steps} steps on {result.device})")
        return {"OUTPUT": result.model, "REPORT": result.report.get("html"), "REPORT_JSON": result.report.get("json"),
                "ABSREL_BEFORE": result.absrel_before, "ABSREL_AFTER": result.absrel_after}
