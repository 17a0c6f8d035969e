"""street2gis:capture — record the sensors of a capture configuration into a
recording folder (docs/capture.md)."""
import threading

from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputFolder,
                       QgsProcessingParameterFile, QgsProcessingParameterFolderDestination,
                       QgsProcessingParameterNumber)

from .base import Street2GisAlgorithm


class CaptureAlgorithm(Street2GisAlgorithm):
    NAME = "capture"
    DISPLAY_NAME = "Capture (record sensors)"
    GROUP = "Recording"
    GROUP_ID = "recording"
    REQUIRES = (("serial", "pyserial"), ("pyubx2", "pyubx2"), ("cv2", "opencv-python-headless"))
    HELP = (
        "Records GNSS (u-blox ZED-F9P), IMU (WitMotion HWT901B), LiDAR (Ouster, through "
        "ouster-sdk), UVC cameras (the ZED2i as a side-by-side stereo device) and a sound "
        "input into a recording folder that <i>street2gis:import_recording</i> reads. Every "
        "byte received is stored as received, with its host receive time; files are fsynced "
        "at least once a second and rotated, the manifest is rewritten at every rotation, "
        "unplugged devices are reopened, and a full disk stops the recording cleanly.<br><br>"
        "<b>CONFIG</b>: the capture configuration (JSON; see capture/example_config.json and "
        "docs/capture.md). capture/example_sim_config.json records simulated devices: no "
        "hardware needed.<br>"
        "<b>DURATION</b>: seconds to record; 0 = until cancelled or stopped from the control "
        "socket (<i>python capture ctl OUTPUT/control.sock stop</i>) or the keypad.<br>"
        "<b>OUTPUT</b>: a new folder for the recording.<br>"
        "Progress shows each sensor's rate. Cancelling stops the recording and keeps it.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            "CONFIG", "Capture configuration (JSON)", extension="json"))
        self.addParameter(QgsProcessingParameterNumber(
            "DURATION", "Duration (s, 0 = until stopped)", QgsProcessingParameterNumber.Double,
            defaultValue=0.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterFolderDestination("OUTPUT", "Recording folder"))
        self.addOutput(QgsProcessingOutputFolder("RECORDING", "Recording folder"))
        self.addOutput(QgsProcessingOutputFile("MANIFEST", "Manifest (recording.json)"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.progress import Progress
        from ..capture.recorder import record
        lines, lock = [], threading.Lock()

        def echo(line):                  # driver threads: queue the line ...
            with lock:
                lines.append(line)

        def flush():                     # ... this thread hands it to QGIS
            with lock:
                pending, lines[:] = list(lines), []
            for line in pending:
                feedback.pushInfo(line)

        def on_progress(fraction, message):
            flush()
            feedback.setProgress(100.0 * fraction)
            if message:
                feedback.setProgressText(message)

        try:
            summary = record(self.parameterAsFile(parameters, "CONFIG", context),
                             self.parameterAsString(parameters, "OUTPUT", context),
                             self.parameterAsDouble(parameters, "DURATION", context),
                             progress=Progress(on_progress, feedback.isCanceled), echo=echo,
                             stdin_keys=False)
        finally:
            flush()
        for name, st in summary["sensors"].items():
            feedback.pushInfo(f"{name}: {st['state']}, {st['units']} {st['unit']}, "
                              f"mean {st['mean_rate_hz']} /s, {st['bytes']} bytes, "
                              f"{st['garbage_bytes']} garbage bytes, {st['gaps']} gaps"
                              + (f", error: {st['error']}" if st["error"] else ""))
        feedback.pushInfo(f"recording {summary['status']} ({summary['stop_reason']}) after "
                          f"{summary['duration_s']} s")
        return {"OUTPUT": summary["output"], "RECORDING": summary["output"],
                "MANIFEST": summary["manifest"]}
