"""street2gis:train_street2sat — fine-tune the street-to-satellite generator on a
user's mapped rides and orthophoto (models/fine_tune_street2sat.py)."""
from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputNumber, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterRasterLayer)

from .base import Street2GisAlgorithm
from .training_parameters import add_hold_out_and_budget, hold_out_and_budget


class TrainStreet2SatAlgorithm(Street2GisAlgorithm):
    NAME = "train_street2sat"
    DISPLAY_NAME = "Fine-tune the street2sat generator"
    GROUP = "Training"
    GROUP_ID = "training"
    REQUIRES = (("torch", "torch"), ("onnx", "onnx"), ("onnxruntime", "onnxruntime"),
                ("cv2", "opencv-python-headless"), ("rasterio", "rasterio"))
    HELP = (
        "Fine-tunes the street-to-satellite generator (build_tilemap's and localize_images's GENERATOR) on your "
        "mapped rides: each street image with a position and heading is paired with the heading-aligned "
        "orthophoto square ahead of the camera. <b>VALIDATION_FRACTION</b> of the <b>BLOCK_SIZE</b> (50 m) blocks "
        "holding frames is "
        "held out whole; <b>REPORT</b> gives the view L1 on those frames before and after. <b>TIME_LIMIT</b> "
        "(minutes) covers cutting the pairs and training. Seeded; on the GPU when torch sees one. Cancel keeps "
        "nothing. See docs/fine-tuning.md.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile("INPUT", "Session GeoPackage(s) ('a.gpkg;b.gpkg', "
                                                     "'folder/*.gpkg')"))
        self.addParameter(QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto"))
        self.addParameter(QgsProcessingParameterFile("BASE_MODEL", "Generator ONNX to start from (default: "
                                                     "shipped)", extension="onnx", optional=True))
        add_hold_out_and_budget(self)
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT", "Fine-tuned generator", "ONNX (*.onnx)"))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report", "HTML (*.html)"))
        self.addOutput(QgsProcessingOutputFile("REPORT_JSON", "Report figures (JSON)"))
        self.addOutput(QgsProcessingOutputNumber("L1_BEFORE", "View L1 on the held-out frames, before"))
        self.addOutput(QgsProcessingOutputNumber("L1_AFTER", "View L1 on the held-out frames, after"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.progress import UserError
        from ..algorithms.scaling.inputs import session_paths
        from ..models.fine_tune_street2sat import Street2SatFineTuneOptions, fine_tune_street2sat
        layer = self.parameterAsRasterLayer(parameters, "ORTHOPHOTO", context)
        if layer is None:
            raise UserError("ORTHOPHOTO is not a raster layer.")
        options = Street2SatFineTuneOptions(
            sessions=session_paths(self.parameterAsFile(parameters, "INPUT", context)), orthophoto=layer.source(),
            base_model=self.parameterAsFile(parameters, "BASE_MODEL", context) or "",
            **hold_out_and_budget(self, parameters, context),
            output=self.parameterAsFileOutput(parameters, "OUTPUT", context),
            report=self.parameterAsFileOutput(parameters, "REPORT", context))
        result = fine_tune_street2sat(options, progress=progress)
        for w in result.warnings:
            feedback.pushWarning(w)
        feedback.pushInfo(f"view L1 on the held-out frames: {result.l1_before:.4f} before, {result.l1_after:.4f} "
                          f"after ({result.train_pairs} pairs, {result.device})")
        return {"OUTPUT": result.model, "REPORT": result.report.get("html"), "REPORT_JSON": result.report.get("json"),
                "L1_BEFORE": result.l1_before, "L1_AFTER": result.l1_after}
