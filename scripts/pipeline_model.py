"""Write models/street2gis_pipeline.model3, the graphical model shipped with
the plugin: import_recording -> sync_streams -> street_to_gis ->
raster_to_polygons -> evaluate_gis. Run it again after a parameter of one of
those algorithms changes (the model stores parameter names):

    QT_QPA_PLATFORM=offscreen .venv/bin/python scripts/pipeline_model.py

The model opens in the Graphical Modeler and runs headless:
    scripts/qgis_process run models/street2gis_pipeline.model3 -- RECORDING=... ORTHOPHOTO=... REFERENCE=... ...
"""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "street2gis_pipeline.model3"


def build_model():
    from qgis.core import (QgsProcessingModelAlgorithm, QgsProcessingModelChildAlgorithm,
                           QgsProcessingModelChildParameterSource as Source, QgsProcessingModelOutput,
                           QgsProcessingModelParameter, QgsProcessingParameterBoolean, QgsProcessingParameterFile,
                           QgsProcessingParameterNumber, QgsProcessingParameterRasterLayer)
    from qgis.PyQt.QtCore import QPointF

    model = QgsProcessingModelAlgorithm("street2gis_pipeline", "Street2GIS pipeline", "Street2GIS")
    model.setHelpContent({"ALG_DESC": "A recording to mapped layers and their evaluation: import the recording "
                          "into a session, sync its streams, map street images to a class raster "
                          "(street_to_gis), convert it to polygons and compare them with reference layers."})
    inputs = [
        QgsProcessingParameterFile("RECORDING", "Recording folder", behavior=QgsProcessingParameterFile.Folder),
        QgsProcessingParameterRasterLayer("ORTHOPHOTO", "Orthophoto"),
        QgsProcessingParameterFile("REFERENCE", "Reference layers (GeoPackage) or class raster"),
        QgsProcessingParameterNumber("FRAME_SPACING", "Map frames at least this far apart (m)",
                                     QgsProcessingParameterNumber.Double, 4.0, minValue=0.0),
        QgsProcessingParameterNumber("RADIUS", "Radius mapped around each frame (m)",
                                     QgsProcessingParameterNumber.Double, 70.0, minValue=5.0),
        QgsProcessingParameterBoolean("ALIGN", "Align before scoring (ORB + RANSAC + ECC)", defaultValue=True),
    ]
    for k, definition in enumerate(inputs):
        component = QgsProcessingModelParameter(definition.name())
        component.setPosition(QPointF(120, 80 + 90 * k))
        model.addModelParameter(definition, component)

    def child(child_id, alg_id, x, sources, outputs=()):
        step = QgsProcessingModelChildAlgorithm(alg_id)
        step.setChildId(child_id)
        step.setDescription(child_id.replace("_", " "))
        step.setPosition(QPointF(x, 260))
        for name, source in sources.items():
            step.addParameterSources(name, [source])
        for definition in step.algorithm().parameterDefinitions():  # the rest at their defaults, as the dialog does
            if (definition.name() not in sources and not definition.isDestination()
                    and definition.defaultValue() is not None):
                step.addParameterSources(definition.name(), [Source.fromStaticValue(definition.defaultValue())])
        model_outputs = {}
        for output_name, child_output, description in outputs:
            out = QgsProcessingModelOutput(output_name, description)
            out.setChildOutputName(child_output)
            out.setChildId(child_id)
            out.setPosition(QPointF(x, 400))
            model_outputs[output_name] = out
        step.setModelOutputs(model_outputs)
        model.addChildAlgorithm(step)

    child("import_recording", "street2gis:import_recording", 380,
          {"INPUT": Source.fromModelParameter("RECORDING")},
          [("SESSION", "OUTPUT", "Session GeoPackage")])
    child("sync_streams", "street2gis:sync_streams", 600,
          {"INPUT": Source.fromChildOutput("import_recording", "OUTPUT")})
    child("street_to_gis", "street2gis:street_to_gis", 820,
          {"INPUT": Source.fromChildOutput("sync_streams", "OUTPUT"),
           "ORTHOPHOTO": Source.fromModelParameter("ORTHOPHOTO"),
           "FRAME_SPACING": Source.fromModelParameter("FRAME_SPACING"),
           "RADIUS": Source.fromModelParameter("RADIUS")},
          [("CLASSES", "OUTPUT_CLASSES", "Class raster"), ("ELEVATION", "OUTPUT_ELEVATION", "Elevation")])
    child("raster_to_polygons", "street2gis:raster_to_polygons", 1040,
          {"INPUT": Source.fromChildOutput("street_to_gis", "OUTPUT_CLASSES")},
          [("POLYGONS", "OUTPUT", "Polygons")])
    child("evaluate_gis", "street2gis:evaluate_gis", 1260,
          {"GENERATED": Source.fromChildOutput("raster_to_polygons", "OUTPUT"),
           "REFERENCE": Source.fromModelParameter("REFERENCE"),
           "ALIGN": Source.fromModelParameter("ALIGN")},
          [("REPORT", "OUTPUT_FOLDER", "Evaluation report folder")])
    return model


def write_model(build, path):
    """Start QGIS headless with the street2gis provider, build a model with
    ``build()`` and write it to ``path`` (shared by the scripts that write the
    shipped .model3 files)."""
    from qgis.core import QgsApplication
    sys.path.insert(0, str(ROOT / ".build" / "pkg"))
    app = QgsApplication([], False)
    app.initQgis()
    from street2gis.processing_provider.provider import Street2GisProvider
    provider = Street2GisProvider()
    QgsApplication.processingRegistry().addProvider(provider)
    print(f"{len(provider.algorithms())} street2gis algorithms")
    model = build()
    if not model.toFile(str(path)):
        sys.exit(f"could not write {path}")
    ok, problems = model.validate()
    print(f"{path}: {'valid' if ok else 'INVALID: ' + '; '.join(problems)}")


if __name__ == "__main__":
    write_model(build_model, MODEL)
