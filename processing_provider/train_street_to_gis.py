"""street2gis:train_street_to_gis — fine-tune the cross-view and feature models on
a user's sessions, orthophoto and municipal reference (models/fine_tune.py)."""
from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputNumber, QgsProcessingParameterEnum,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterRasterLayer, QgsProcessingParameterString,
                       QgsProcessingParameterVectorDestination)

from .base import Street2GisAlgorithm
from .training_parameters import add_hold_out_and_budget, hold_out_and_budget


class TrainStreetToGisAlgorithm(Street2GisAlgorithm):
    NAME = "train_street_to_gis"
    DISPLAY_NAME = "Fine-tune the Street2GIS models"
    GROUP = "Training"
    GROUP_ID = "training"
    REQUIRES = (("torch", "torch"), ("onnx", "onnx"), ("onnxruntime", "onnxruntime"),
                ("cv2", "opencv-python-headless"), ("rasterio", "rasterio"))
    HELP = (
        "Fine-tunes the cross-view and feature models (street_to_gis's CROSS_VIEW_MODEL and FEATURES_MODEL) on "
        "your own rides, orthophoto and municipal layers. <b>INPUT</b>: session GeoPackage(s) ('a.gpkg;b.gpkg' "
        "or 'folder/*.gpkg'). <b>REFERENCE</b>: the truth, a GeoPackage whose layers are named by class (road, "
        "sidewalk, crosswalk, building, vegetation), or one vector layer with <b>CLASS_FIELD</b> and "
        "<b>CLASS_MAP</b> (e.g. asphalt=road;pavement=sidewalk;house=building;park=vegetation; every value of "
        "the field must be mapped, 'other' included), or a class raster. <b>VALIDATION_FRACTION</b> of the "
        "<b>BLOCK_SIZE</b> (50 m) blocks holding frames is held out whole (never random pixels): its labels are "
        "never trained on. "
        "<b>TIME_LIMIT</b> (minutes) covers cutting the tiles and training; a street_to_gis run with the base "
        "models before and one with the fine-tuned models after measure it on the held-out area. "
        "<b>REPORT</b>: HTML with loss curves, per-class IoU and macro F1 before and after, a picture of the "
        "predictions, and a JSON beside it. Seeded; on the GPU when torch sees one. Cancel keeps nothing "
        "(no checkpoint either). See docs/fine-tuning.md.")

    def initAlgorithm(self, config=None):  # noqa: N802
        from ..algorithms.camera.depth import DEPTH_SOURCES
        self.addParameter(QgsProcessingParameterFile("INPUT", "Session GeoPackage(s) ('a.gpkg;b.gpkg', "
                                                     "'folder/*.gpkg')"))
        self.addParameter(QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto"))
        self.addParameter(QgsProcessingParameterFile("REFERENCE", "Reference: per-class GeoPackage, one layer "
                                                     "(with CLASS_FIELD) or class raster"))
        self.addParameter(QgsProcessingParameterString("CLASS_FIELD", "Class field of a single reference layer",
                                                       optional=True))
        self.addParameter(QgsProcessingParameterString("CLASS_MAP", "Class map (value=class;...)", optional=True))
        self.addParameter(QgsProcessingParameterFile("BASE_MODEL", "Cross-view ONNX to start from (default: "
                                                     "shipped)", extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterFile("BASE_FEATURES_MODEL", "Feature models ONNX to start from "
                                                     "(default: shipped)", extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterEnum("DEPTH_SOURCE", "Street depth", list(DEPTH_SOURCES),
                                                     defaultValue="mono", usesStaticStrings=True))
        add_hold_out_and_budget(self)
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT", "Fine-tuned cross-view model",
                                                                "ONNX (*.onnx)"))
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT_FEATURES", "Fine-tuned feature models "
                                                                "(default: beside OUTPUT)", "ONNX (*.onnx)",
                                                                optional=True, createByDefault=False))
        self.addParameter(QgsProcessingParameterVectorDestination("OUTPUT_VALIDATION_AREA", "Validation area"))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report", "HTML (*.html)"))
        self.addOutput(QgsProcessingOutputFile("REPORT_JSON", "Report figures (JSON)"))
        self.addOutput(QgsProcessingOutputNumber("MACRO_F1_BEFORE", "Macro F1 on the validation area, before"))
        self.addOutput(QgsProcessingOutputNumber("MACRO_F1_AFTER", "Macro F1 on the validation area, after"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.progress import UserError
        from ..algorithms.scaling.inputs import session_paths
        from ..models.fine_tune import FineTuneOptions, fine_tune_street_to_gis
        layer = self.parameterAsRasterLayer(parameters, "ORTHOPHOTO", context)
        if layer is None:
            raise UserError("ORTHOPHOTO is not a raster layer.")
        text = {name: (self.parameterAsString(parameters, name, context) or "").strip()
                for name in ("CLASS_FIELD", "CLASS_MAP")}
        files = {name: self.parameterAsFile(parameters, name, context) or ""
                 for name in ("INPUT", "REFERENCE", "BASE_MODEL", "BASE_FEATURES_MODEL")}
        options = FineTuneOptions(
            sessions=session_paths(files["INPUT"]), orthophoto=layer.source(), reference=files["REFERENCE"],
            class_field=text["CLASS_FIELD"], class_map=text["CLASS_MAP"], base_model=files["BASE_MODEL"],
            base_features=files["BASE_FEATURES_MODEL"],
            depth_source=self.parameterAsEnumString(parameters, "DEPTH_SOURCE", context),
            **hold_out_and_budget(self, parameters, context),
            output=self.parameterAsFileOutput(parameters, "OUTPUT", context),
            output_features=self.parameterAsFileOutput(parameters, "OUTPUT_FEATURES", context) or "",
            output_validation_area=self.parameterAsOutputLayer(parameters, "OUTPUT_VALIDATION_AREA", context),
            report=self.parameterAsFileOutput(parameters, "REPORT", context))
        result = fine_tune_street_to_gis(options, progress=progress)
        for w in result.warnings:
            feedback.pushWarning(w)
        feedback.pushInfo(f"macro F1 on the validation area: {result.before['macro_f1']:.3f} before, "
                          f"{result.after['macro_f1']:.3f} after ({result.steps} steps on {result.device})")
        return {"OUTPUT": result.model, "OUTPUT_FEATURES": result.features,
                "OUTPUT_VALIDATION_AREA": result.validation_area, "REPORT": result.report.get("html"),
                "REPORT_JSON": result.report.get("json"), "MACRO_F1_BEFORE": result.before["macro_f1"],
                "MACRO_F1_AFTER": result.after["macro_f1"]}
