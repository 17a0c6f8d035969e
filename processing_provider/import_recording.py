"""street2gis:import_recording — a recording folder or a single sensor file
into a session GeoPackage (contract 2)."""
from qgis.core import (QgsProcessingOutputNumber, QgsProcessingOutputString,
                       QgsProcessingParameterBoolean, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterNumber)

from .base import Street2GisAlgorithm
from .styled_outputs import load_session_on_completion


class ImportRecordingAlgorithm(Street2GisAlgorithm):
    NAME = "import_recording"
    DISPLAY_NAME = "Import recording"
    GROUP = "Recording"
    GROUP_ID = "recording"
    REQUIRES = (("pyubx2", "pyubx2"), ("pynmeagps", "pynmeagps"), ("cv2", "opencv-python-headless"),
                ("exifread", "exifread"))
    HELP = (
        "Reads a recording and writes a session GeoPackage that opens in QGIS: "
        "<i>trajectory</i> (GNSS fixes: time, fix type, accuracy, speed, heading), one "
        "<i>frames_&lt;stream&gt;</i> layer per frame stream (time, file, clock offset, "
        "interpolated position), <i>imu</i>, and empty <i>sync</i>, <i>calibration</i> and "
        "<i>audio_events</i> layers for the next steps.<br><br>"
        "<b>INPUT</b>: a recording folder (with recording.json, docs/recording-format.md), or "
        "one source: a UBX or NMEA log (NAV-PVT preferred, NMEA GGA/RMC/VTG as fallback; GPS "
        "time to UTC), a GPX track, a Street2GIS <i>datapoints.csv</i>, a folder of geotagged "
        "JPEGs (EXIF GPS), an Ouster pcap (its metadata JSON beside it or in <b>METADATA</b>; "
        "needs the optional package ouster-sdk), a folder of PCD scans, an image folder, a "
        "video or a WAV.<br>"
        "Frames are geotagged by interpolating the trajectory at their time, never "
        "extrapolated: the <i>geotag</i> field says why a frame has no position. Corrupt "
        "records are dropped and counted; the log lists per-stream counts, time spans and "
        "what was dropped. A failed or cancelled run leaves no GeoPackage behind.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            "INPUT", "Recording folder or sensor file", behavior=QgsProcessingParameterFile.Folder,
            optional=False))  # Folder behaviour also accepts a file path (a log, a pcap)
        self.addParameter(QgsProcessingParameterFile(
            "METADATA", "Ouster metadata JSON (for a pcap; default: beside it)",
            extension="json", optional=True))
        self.addParameter(QgsProcessingParameterBoolean(
            "CHECK_IMAGES", "Check that every image decodes", defaultValue=True))
        self.addParameter(QgsProcessingParameterNumber(
            "MAX_TRACK_GAP", "Longest GNSS gap to interpolate across (s)",
            QgsProcessingParameterNumber.Double, defaultValue=5.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterFileDestination(
            "OUTPUT", "Session GeoPackage", fileFilter="GeoPackage (*.gpkg)"))
        self.addOutput(QgsProcessingOutputString("KIND", "Input kind"))
        self.addOutput(QgsProcessingOutputNumber("FIXES", "GNSS fixes"))
        self.addOutput(QgsProcessingOutputNumber("DROPPED", "Records dropped"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.io.recording_reader import import_recording
        source = self.parameterAsString(parameters, "INPUT", context)
        metadata = self.parameterAsString(parameters, "METADATA", context) or None
        output = self.parameterAsFileOutput(parameters, "OUTPUT", context)
        result = import_recording(
            input_path=source, output_gpkg=output, metadata=metadata,
            check_images=self.parameterAsBool(parameters, "CHECK_IMAGES", context),
            max_gap_s=self.parameterAsDouble(parameters, "MAX_TRACK_GAP", context), progress=progress)
        for report in result.reports:
            feedback.pushInfo(report.summary())
            for note in report.notes:
                feedback.pushInfo("  " + note)
        for layer, n in result.counts.items():
            feedback.pushInfo(f"{layer}: {n} features")
        load_session_on_completion(context, output)
        return {"OUTPUT": output, "KIND": result.kind, "FIXES": result.counts.get("trajectory", 0),
                "DROPPED": sum(r.n_dropped for r in result.reports)}
