"""Write models/fine_tune_and_map.model3: train_street_to_gis -> street_to_gis -> raster_to_polygons
(as scripts/pipeline_model.py writes the pipeline model): `.venv/bin/python scripts/fine_tune_model.py`."""
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "fine_tune_and_map.model3"


def build_model():
    from qgis.core import (QgsProcessingModelAlgorithm, QgsProcessingModelChildAlgorithm,
                           QgsProcessingModelChildParameterSource as Source, QgsProcessingModelOutput,
                           QgsProcessingModelParameter, QgsProcessingParameterFile, QgsProcessingParameterNumber,
                           QgsProcessingParameterRasterLayer, QgsProcessingParameterString)
    from qgis.PyQt.QtCore import QPointF
    model = QgsProcessingModelAlgorithm("fine_tune_and_map", "Fine-tune and map", "Street2GIS")
    model.setHelpContent({"ALG_DESC": "Fine-tune the cross-view and feature models on your sessions, orthophoto "
                          "and municipal reference (train_street_to_gis), map the sessions with the fine-tuned "
                          "models (street_to_gis) and turn the class raster into polygons (raster_to_polygons)."})
    inputs = [
        QgsProcessingParameterFile("SESSIONS", "Session GeoPackage(s) ('a.gpkg;b.gpkg', 'folder/*.gpkg')"),
        QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto"),
        QgsProcessingParameterFile("REFERENCE", "Reference: per-class GeoPackage, one layer or class raster"),
        QgsProcessingParameterString("CLASS_FIELD", "Class field of a single reference layer", optional=True),
        QgsProcessingParameterString("CLASS_MAP", "Class map (value=class;...)", optional=True),
        QgsProcessingParameterNumber("VALIDATION_FRACTION", "Share of the area held out",
                                     QgsProcessingParameterNumber.Double, 0.3, minValue=0.05, maxValue=0.9),
        QgsProcessingParameterNumber("BLOCK_SIZE", "Side of the hold-out blocks (m)",
                                     QgsProcessingParameterNumber.Double, 50.0, minValue=2.0),
        QgsProcessingParameterNumber("TIME_LIMIT", "Time limit of the fine-tuning (minutes)",
                                     QgsProcessingParameterNumber.Double, 15.0, minValue=0.1),
    ]
    for k, definition in enumerate(inputs):
        component = QgsProcessingModelParameter(definition.name())
        component.setPosition(QPointF(120, 80 + 80 * k))
        model.addModelParameter(definition, component)

    def child(child_id, alg_id, x, sources, outputs=()):
        step = QgsProcessingModelChildAlgorithm(alg_id)
        step.setChildId(child_id)
        step.setDescription(child_id.replace("_", " "))
        step.setPosition(QPointF(x, 260))
        for name, source in sources.items():
            step.addParameterSources(name, [source])
        for definition in step.algorithm().parameterDefinitions():
            if (definition.name() not in sources and not definition.isDestination()
                    and definition.defaultValue() is not None):
                step.addParameterSources(definition.name(), [Source.fromStaticValue(definition.defaultValue())])
        model_outputs = {}
        for output_name, child_output, description in outputs:
            out = QgsProcessingModelOutput(output_name, description)
            out.setChildOutputName(child_output)
            out.setChildId(child_id)
            out.setPosition(QPointF(x, 420 + 40 * len(model_outputs)))
            model_outputs[output_name] = out
        step.setModelOutputs(model_outputs)
        model.addChildAlgorithm(step)

    child("train_street_to_gis", "street2gis:train_street_to_gis", 420,
          {"INPUT": Source.fromModelParameter("SESSIONS"), "ORTHOPHOTO": Source.fromModelParameter("ORTHOPHOTO"),
           "REFERENCE": Source.fromModelParameter("REFERENCE"), "CLASS_FIELD": Source.fromModelParameter("CLASS_FIELD"),
           "CLASS_MAP": Source.fromModelParameter("CLASS_MAP"),
           "VALIDATION_FRACTION": Source.fromModelParameter("VALIDATION_FRACTION"),
           "BLOCK_SIZE": Source.fromModelParameter("BLOCK_SIZE"), "TIME_LIMIT": Source.fromModelParameter("TIME_LIMIT")},
          [("MODEL", "OUTPUT", "Fine-tuned cross-view model"),
           ("FEATURES_MODEL", "OUTPUT_FEATURES", "Fine-tuned feature models"),
           ("VALIDATION_AREA", "OUTPUT_VALIDATION_AREA", "Validation area"), ("REPORT", "REPORT", "Report")])
    child("street_to_gis", "street2gis:street_to_gis", 700,
          {"INPUT": Source.fromModelParameter("SESSIONS"), "ORTHOPHOTO": Source.fromModelParameter("ORTHOPHOTO"),
           "CROSS_VIEW_MODEL": Source.fromChildOutput("train_street_to_gis", "OUTPUT"),
           "FEATURES_MODEL": Source.fromChildOutput("train_street_to_gis", "OUTPUT_FEATURES")},
          [("CLASSES", "OUTPUT_CLASSES", "Class raster"), ("ELEVATION", "OUTPUT_ELEVATION", "Elevation")])
    child("raster_to_polygons", "street2gis:raster_to_polygons", 980,
          {"INPUT": Source.fromChildOutput("street_to_gis", "OUTPUT_CLASSES")},
          [("POLYGONS", "OUTPUT", "Polygons")])
    model.childAlgorithm("street_to_gis").setDependencies([])
    return model


if __name__ == "__main__":
    from pipeline_model import write_model  # scripts/, beside this file
    write_model(build_model, MODEL)
