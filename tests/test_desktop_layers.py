"""Layers in (processing_provider/layer_inputs.py: URI, layer id, layer object)
and styled layers out (session_layers.py, styled_outputs.py), headless; and
progress text sent only when it changes (base.py)."""
import numpy as np
import pytest


@pytest.fixture(scope="module")
def session_gpkg(tmp_path_factory):
    """A small session written by the core writer: 12 fixes, 6 stereo frames."""
    from street2gis.algorithms.session import write_session
    folder = tmp_path_factory.mktemp("session")
    t0 = 1_726_995_600_000_000_000
    n = 12
    trajectory = {"lat": 58.38 + np.arange(n) * 1e-5, "lon": np.full(n, 26.72), "host_time_ns": t0 + np.arange(n) * 10**8,
                  "fix_type": np.array([3] * 10 + [2, 0]), "rtk": np.array([2, 2, 1] + [0] * 9),
                  "fix": np.array(["3D"] * 12, dtype=object), "h_acc": np.full(n, 0.5), "speed": np.full(n, 1.5)}
    k = 6
    frames = {"stereo": {"lat": 58.38 + np.arange(k) * 2e-5, "lon": np.full(k, 26.72),
                         "host_time_ns": t0 + np.arange(k) * 2 * 10**8, "frame": np.arange(k),
                         "file": np.array([f"left/{i:06d}.png" for i in range(k)], dtype=object),
                         "heading": np.full(k, 10.0)}}
    path = folder / "session.gpkg"
    write_session(path, trajectory, frames, info={"recording": str(folder / "recording")})
    return path


def test_layer_inputs_every_form(qgis_app, session_gpkg):
    from qgis.core import (QgsProcessingContext, QgsProcessingFeatureSourceDefinition, QgsProject,
                           QgsVectorLayer)
    from street2gis.processing_provider.layer_inputs import LayerSource, layer_source, session_and_stream
    uri = f"{session_gpkg}|layername=frames_stereo"
    want = LayerSource(str(session_gpkg), "frames_stereo")
    project = QgsProject()
    layer = QgsVectorLayer(uri, "frames", "ogr")
    assert layer.isValid()
    project.addMapLayer(layer)
    context = QgsProcessingContext()
    context.setProject(project)
    assert layer_source(uri, context) == want                                   # URI
    assert layer_source(layer.id(), context) == want                            # project layer id
    assert layer_source(layer, context) == want                                 # layer object
    assert layer_source(QgsProcessingFeatureSourceDefinition(layer.id(), True), context) == want
    assert layer_source(str(session_gpkg), context) == LayerSource(str(session_gpkg), None)
    assert layer_source(f"{session_gpkg}|layerid=0", context).layer_name == "trajectory"
    assert layer_source("", context) is None
    assert session_and_stream(want) == (str(session_gpkg), "stereo")
    from street2gis.algorithms.progress import UserError
    with pytest.raises(UserError, match="neither a file nor a layer"):
        layer_source("no_such_layer", context)


def test_session_layers_are_styled_and_temporal(qgis_app, session_gpkg):
    from street2gis.processing_provider.session_layers import FIX_QUALITY, session_layers
    frames, points, line = session_layers(session_gpkg)
    assert [lyr.isValid() for lyr in (frames, points, line)] == [True] * 3
    assert [c.label() for c in points.renderer().categories()] == [q for q, _ in FIX_QUALITY]
    assert points.temporalProperties().isActive() and frames.temporalProperties().isActive()
    assert points.temporalProperties().startField() == "time_utc"
    assert "<img src=\"file://" in frames.mapTipTemplate() and "/recording/stereo/" in frames.mapTipTemplate()
    assert line.featureCount() == 1 and line.getFeature(1).geometry().constGet().numPoints() == 12


def test_outputs_load_styled_after_the_run(qgis_app, session_gpkg, tmp_path):
    from qgis.core import QgsProcessingContext, QgsProcessingFeedback, QgsProject, QgsVectorLayer
    from street2gis.algorithms.styles import polygons_qml
    from street2gis.processing_provider.styled_outputs import (load_on_completion, load_session_on_completion,
                                                               style_on_completion)
    context = QgsProcessingContext()
    assert not style_on_completion(context, str(tmp_path / "x.gpkg"))       # not to be loaded: nothing set
    project = QgsProject()      # the context does not own it
    context.setProject(project)
    assert load_session_on_completion(context, str(session_gpkg))
    loads = context.layersToLoadOnCompletion()
    assert set(loads) == {f"{session_gpkg}|layername=trajectory", f"{session_gpkg}|layername=frames_stereo"}
    uri = f"{session_gpkg}|layername=trajectory"
    layer = QgsVectorLayer(uri, "t", "ogr")
    loads[uri].postProcessor().postProcessLayer(layer, context, QgsProcessingFeedback())
    assert layer.renderer().type() == "categorizedSymbol" and layer.temporalProperties().isActive()
    qml = tmp_path / "polygons.qml"
    qml.write_text(polygons_qml())
    gpkg = str(tmp_path / "polygons.gpkg")
    assert load_on_completion(context, gpkg, "polygons")
    assert context.layersToLoadOnCompletion()[gpkg].postProcessor().qml == str(qml)   # the QML beside it


def test_progress_text_only_when_it_changes():
    from street2gis.processing_provider.base import Street2GisAlgorithm

    class Feedback:
        def __init__(self):
            self.texts, self.values = [], []

        def setProgress(self, value):  # noqa: N802 (QGIS API)
            self.values.append(value)

        def setProgressText(self, text):  # noqa: N802
            self.texts.append(text)

        def isCanceled(self):  # noqa: N802
            return False

        def pushInfo(self, text):  # noqa: N802
            pass

    feedback = Feedback()
    progress = Street2GisAlgorithm.progress_for(feedback)
    for i in range(50):
        progress(i / 50, "reading GNSS log")
    progress(1.0, "writing the session")
    progress(1.0, None)
    assert feedback.texts == ["reading GNSS log", "writing the session"]
    assert len(feedback.values) == 52


def test_output_formats_offered_are_those_written(qgis_app):
    from qgis.core import QgsApplication
    provider = QgsApplication.processingRegistry().providerById("street2gis")
    assert provider.supportedOutputVectorLayerExtensions() == ["gpkg", "shp"]
    assert provider.supportedOutputRasterLayerExtensions() == ["tif"]
    alg = provider.algorithm("raster_to_polygons")
    assert alg.parameterDefinition("OUTPUT").supportedOutputVectorLayerExtensions() == ["gpkg", "shp"]


def test_layer_forms_through_processing_run(qgis_app, session_gpkg):
    """An algorithm with a vector-layer parameter and a file parameter read
    through parameter_as_layer_source, run by processing.run as the desktop does."""
    import processing
    from qgis.core import (QgsProcessingAlgorithm, QgsProcessingContext, QgsProcessingFeedback,
                           QgsProcessingOutputString, QgsProcessingParameterFile, QgsProcessingParameterVectorLayer,
                           QgsProject, QgsVectorLayer)
    from street2gis.processing_provider.layer_inputs import parameter_as_layer_source

    class Probe(QgsProcessingAlgorithm):
        def name(self):
            return "probe"

        def createInstance(self):  # noqa: N802 (QGIS API)
            return Probe()

        def initAlgorithm(self, config=None):  # noqa: N802
            self.addParameter(QgsProcessingParameterVectorLayer("FRAMES", "Frames", optional=True))
            self.addParameter(QgsProcessingParameterFile("INPUT", "File", optional=True))
            self.addOutput(QgsProcessingOutputString("SOURCE", "Source"))

        def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
            src = (parameter_as_layer_source(self, parameters, "FRAMES", context)
                   or parameter_as_layer_source(self, parameters, "INPUT", context))
            return {"SOURCE": src.uri()}

    uri = f"{session_gpkg}|layername=frames_stereo"
    project = QgsProject()
    layer = QgsVectorLayer(uri, "frames", "ogr")
    project.addMapLayer(layer)
    context = QgsProcessingContext()
    context.setProject(project)

    def run(params):
        return processing.run(Probe(), params, context=context, feedback=QgsProcessingFeedback())["SOURCE"]

    assert run({"FRAMES": uri}) == uri
    assert run({"FRAMES": layer.id()}) == uri
    assert run({"FRAMES": layer}) == uri
    assert run({"INPUT": uri}) == uri             # a file parameter given a URI


def test_session_inputs_take_a_loaded_layer(qgis_app, session_gpkg, tmp_path):
    """A session step's INPUT lists the project's layers: any layer of a session (object,
    id, URI) or the file itself stands for the GeoPackage; anything else is refused by name."""
    from qgis.core import QgsApplication, QgsProcessingContext, QgsProject, QgsVectorLayer
    from street2gis.algorithms.progress import UserError
    from street2gis.processing_provider.layer_inputs import parameter_as_session
    provider = QgsApplication.processingRegistry().providerById("street2gis")
    layer = QgsVectorLayer(f"{session_gpkg}|layername=frames_stereo", "frames", "ogr")
    project = QgsProject()
    project.addMapLayer(layer)
    context = QgsProcessingContext()
    context.setProject(project)
    for alg_id, name in (("sync_streams", "INPUT"), ("detect_audio_events", "INPUT"),
                         ("segment_sidewalks", "INPUT"), ("calibrate_lidar_camera", "SESSION")):
        alg = provider.algorithm(alg_id)
        assert alg.parameterDefinition(name).type() == "vector", alg_id
        for value in (layer, layer.id(), layer.source(), str(session_gpkg)):
            assert parameter_as_session(alg, {name: value}, name, context) == str(session_gpkg)
    other = tmp_path / "classes.tif"
    other.write_bytes(b"")
    with pytest.raises(UserError, match="not a session GeoPackage"):
        parameter_as_session(provider.algorithm("sync_streams"), {"INPUT": str(other)}, "INPUT", context)
