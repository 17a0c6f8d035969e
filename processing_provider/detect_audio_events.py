"""street2gis:detect_audio_events — urban sound events from the recorder's
track: onsets, a log-mel classifier (ONNX, with its contract), each event
placed on the trajectory at its onset's host time."""
from qgis.core import (QgsProcessing, QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterString, QgsProcessingParameterVectorDestination)

from .base import Street2GisAlgorithm
from .layer_inputs import parameter_as_session, session_parameter
from .styled_outputs import style_on_completion


class DetectAudioEventsAlgorithm(Street2GisAlgorithm):
    NAME = "detect_audio_events"
    DISPLAY_NAME = "Detect audio events"
    GROUP = "Street2GIS"
    GROUP_ID = "street2gis"
    REQUIRES = (("onnxruntime", "onnxruntime"), ("scipy", "scipy"))
    HELP = (
        "Finds the urban sound events of a ride (car horn, siren, dog bark, engine idling, jackhammer, "
        "drilling, children playing, street music, bicycle bell, footsteps, door slam, bus) and puts "
        "each on the map where the rider was when it began.<br>"
        "<b>INPUT</b>: a session GeoPackage (Import recording), or any of its layers loaded in the "
        "project: its recorder track, timed by the "
        "recorder's host index, and its trajectory; the events also replace the session's "
        "<i>audio_events</i> layer. Or leave INPUT empty and give <b>WAV</b> with <b>TRAJECTORY</b> "
        "(a session GeoPackage or a GPX track) and <b>WAV_START</b> (the first sample's UTC time, "
        "ISO 8601; empty: the trajectory's first fix).<br>"
        "<b>MODEL</b>: an ONNX classifier with the Street2GIS contract (task "
        "audio_event_classification, its class list in the metadata; docs/audio.md); empty: the "
        "shipped one, trained on synthesised sounds only.<br>"
        "<b>OUTPUT</b>: points with class, confidence, start_s and end_s (seconds on the recorder's "
        "track), host_time_ns, top5. <b>REPORT</b> (optional): HTML with a timeline, and JSON beside it.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(session_parameter(optional=True))
        self.addParameter(QgsProcessingParameterFile("WAV", "WAV file (instead of a session)",
                                                     extension="wav", optional=True))
        self.addParameter(QgsProcessingParameterFile("TRAJECTORY", "Trajectory for the WAV (session or GPX)",
                                                     optional=True))
        self.addParameter(QgsProcessingParameterString("WAV_START", "WAV start time (UTC, ISO 8601)",
                                                       optional=True))
        self.addParameter(QgsProcessingParameterFile("MODEL", "Classifier (ONNX; empty: shipped)",
                                                     extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterVectorDestination("OUTPUT", "Audio events",
                                                                  QgsProcessing.TypeVectorPoint))
        self.addParameter(QgsProcessingParameterFileDestination("REPORT", "Report (HTML)", "HTML (*.html)",
                                                                optional=True, createByDefault=False))
        self.addOutput(QgsProcessingOutputNumber("EVENTS", "Number of events"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.audio.events import detect_audio_events, utc_ns
        from ..algorithms.audio.report import write_report
        out = self.parameterAsOutputLayer(parameters, "OUTPUT", context).split("|")[0]
        if not out.lower().endswith(".gpkg"):
            raise QgsProcessingException("OUTPUT must be a GeoPackage (.gpkg).")
        session = parameter_as_session(self, parameters, "INPUT", context)
        wav = self.parameterAsFile(parameters, "WAV", context) or None
        start = self.parameterAsString(parameters, "WAV_START", context).strip()
        events = detect_audio_events(
            session=session, wav=wav, trajectory=self.parameterAsFile(parameters, "TRAJECTORY", context) or None,
            wav_start_ns=utc_ns(start) if start else None,
            model=self.parameterAsFile(parameters, "MODEL", context) or None, output=out, progress=progress)
        for line in events.log:
            feedback.pushInfo(line)
        results = {"OUTPUT": out, "EVENTS": len(events.start_s)}
        report = self.parameterAsFileOutput(parameters, "REPORT", context)
        if report:
            results["REPORT"] = write_report(report, events)["html"]
        style_on_completion(context, self.parameterAsOutputLayer(parameters, "OUTPUT", context))
        return results
