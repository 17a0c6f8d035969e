"""street2gis:calibrate_lidar_camera — LiDAR-to-camera extrinsics from a
black-square target, found automatically (or from hand correspondences)."""
from qgis.core import (QgsProcessingOutputNumber, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterNumber,
                       QgsProcessingParameterString)

from .base import Street2GisAlgorithm
from .layer_inputs import parameter_as_session, session_parameter


class CalibrateLidarCameraAlgorithm(Street2GisAlgorithm):
    NAME = "calibrate_lidar_camera"
    DISPLAY_NAME = "Calibrate LiDAR to camera"
    GROUP = "Recording"
    GROUP_ID = "recording"
    REQUIRES = (("cv2", "opencv-python-headless"), ("pypcd4", "pypcd4"), ("skimage", "scikit-image"))
    HELP = (
        "Estimates X_cam = R·X_lidar + t from a black square target seen by both sensors.<br><br>"
        "<b>INPUT</b>: a LiDAR scan (organised PCD with reflectivity) with its <b>IMAGE</b>, or a "
        "recording / calibration folder whose <i>calibration/scene_NN/</i> hold lidar.pcd + "
        "camera.png (several target poses give a better solve). <b>INTRINSICS</b>: "
        "'fx,fy,cx,cy' (default: the stereo camera's from recording.json); <b>SIDE</b>: the "
        "square's side in metres (default: calibration/target.json, else 0.8).<br>"
        "Without <b>CORRESPONDENCES</b> the target is found in both sensors (cloud cropped "
        "by range/azimuth to the dark blob, plane and square fitted; square detected in the "
        "image to sub-pixel) and solved with OpenCV solvePnPRansac, solvePnPRefineLM and a "
        "plane/border refinement. <b>CORRESPONDENCES</b>: a CSV of x,y,z,u,v rows (the "
        "thesis's manual way). Outputs: extrinsics JSON (R, t, reprojection RMS in px) and an "
        "overlay PNG of the cloud projected into the image, coloured by range.<br>"
        "<b>SESSION</b> (optional): a session GeoPackage, or any of its layers loaded in the "
        "project; the result is also stored as its <i>lidar_to_camera</i> calibration row "
        "(replacing an older one), which street_to_gis's DEPTH_SOURCE lidar reads. With a "
        "session, INPUT may be left empty: the session's recording folder is used.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            "INPUT", "LiDAR scan (PCD) or recording / calibration folder (empty: the session's recording)",
            behavior=QgsProcessingParameterFile.Folder, optional=True))  # a folder, or a .pcd path typed in
        self.addParameter(QgsProcessingParameterFile(
            "IMAGE", "Camera image of the target (with a single scan)", optional=True))
        self.addParameter(QgsProcessingParameterString(
            "INTRINSICS", "Camera intrinsics fx,fy,cx,cy (empty: from recording.json)",
            defaultValue="", optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            "SIDE", "Target square side (m, 0: from target.json)", QgsProcessingParameterNumber.Double,
            defaultValue=0.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterFile(
            "CORRESPONDENCES", "Correspondences CSV (x,y,z,u,v), optional", extension="csv",
            optional=True))
        self.addParameter(session_parameter("SESSION", "Session to store the calibration in (GeoPackage, "
                                            "or one of its layers)", optional=True))
        self.addParameter(QgsProcessingParameterFileDestination(
            "OUTPUT", "Extrinsics JSON", fileFilter="JSON (*.json)"))
        self.addParameter(QgsProcessingParameterFileDestination(
            "OVERLAY", "Overlay PNG", fileFilter="PNG (*.png)", optional=True))
        self.addOutput(QgsProcessingOutputNumber("RMS_PX", "Reprojection RMS (px)"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.calibration import calibrate_lidar_camera
        overlay = self.parameterAsFileOutput(parameters, "OVERLAY", context) or None
        output = self.parameterAsFileOutput(parameters, "OUTPUT", context)
        session_gpkg = parameter_as_session(self, parameters, "SESSION", context)
        result = calibrate_lidar_camera(
            input_path=self.parameterAsString(parameters, "INPUT", context) or None, output_json=output,
            session_gpkg=session_gpkg,
            image=self.parameterAsString(parameters, "IMAGE", context) or None,
            intrinsics=self.parameterAsString(parameters, "INTRINSICS", context) or None,
            side_m=self.parameterAsDouble(parameters, "SIDE", context) or None,
            correspondences=self.parameterAsString(parameters, "CORRESPONDENCES", context) or None,
            overlay_png=overlay, progress=progress)
        feedback.pushInfo(f"R = {result.R.round(6).tolist()}, t = {result.t.round(4).tolist()} m")
        feedback.pushInfo(f"reprojection RMS {result.rms_px:.3f} px over {int(result.inliers.sum())}/"
                          f"{len(result.inliers)} correspondences ({result.method})")
        if session_gpkg:
            feedback.pushInfo(f"stored as the lidar_to_camera calibration of {session_gpkg}")
        out = {"OUTPUT": output, "RMS_PX": result.rms_px}
        if overlay:
            out["OVERLAY"] = overlay
        return out
