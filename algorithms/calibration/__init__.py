"""Target-based LiDAR-camera calibration (METHOD.md §3), automatic.

The target is a black square of known side (on a white board or alone). For
each scene (one LiDAR scan + one camera image of the target) it is found in
both sensors: ``lidar_target`` (plane and square fitted to the dark blob of
the scan -> 4 corners in metres) and ``image_target`` (the square to
sub-pixel -> 4 corners in pixels). ``solve`` gives the 3D corners and their
pixels from all scenes to OpenCV's ``solvePnPRansac`` and then
``solvePnPRefineLM``, and ``refine`` refines the pose against the fitted
planes and borders; the ``result`` is X_cam = R X_lidar + t with the
reprojection RMS in pixels. Correspondences can also be given by hand (the
thesis's way) as a CSV of x,y,z,u,v (``inputs``). ``report`` writes the
extrinsics JSON and the overlay PNG.

``calibrate_lidar_camera`` is the core of street2gis:calibrate_lidar_camera;
given a session it also stores the result as the session's ``lidar_to_camera``
calibration row (what street_to_gis's ``DEPTH_SOURCE=lidar`` reads).
"""
from __future__ import annotations

from ..progress import SILENT
from .image_target import ImageTarget, detect_target_image
from .inputs import load_inputs, parse_intrinsics, read_correspondences
from .lidar_target import LidarTarget, PlaneModel, detect_target_lidar, order_corners_lidar
from .refine import refine_with_planes
from .report import overlay_image, write_extrinsics, write_overlay
from .result import CalibrationResult, rotation_error_deg
from .solve import calibrate_from_scenes, solve_pnp

HAND_METHOD = "hand correspondences + solvePnPRansac + solvePnPRefineLM"
SESSION_ROW = "lidar_to_camera"    # the calibration row's name (frames.py and session_review read it)


def session_calibration_row(result: CalibrationResult, extra: dict | None = None, stream="lidar",
                            reference="stereo") -> dict:
    """The session's ``lidar_to_camera`` calibration row of a result: value_json
    holds what the extrinsics JSON holds (R, t, K, RMS, correspondences)."""
    from datetime import datetime, timezone
    value = result.as_dict()
    value.update(extra or {})
    n = max(len(result.inliers), 1)
    return {"name": SESSION_ROW, "kind": "extrinsics", "stream": stream, "reference": reference,
            "offset_ns": 0, "confidence": float(result.inliers.sum()) / n, "method": result.method,
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "value": value}


def recording_of_session(gpkg) -> str:
    """The recording folder a session was imported from (its calibration scenes are there)."""
    from pathlib import Path
    from .. import session
    from ..progress import UserError
    rec = (session.read_info(gpkg) or {}).get("recording") or ""
    if not rec or not Path(rec).is_dir():
        raise UserError(f"The session {gpkg} does not name a recording folder that exists ({rec or 'none'}): "
                        "give the calibration folder as INPUT.")
    return rec


def calibrate_lidar_camera(input_path, output_json, image=None, intrinsics=None, side_m=None,
                           correspondences=None, overlay_png=None, dist=None, session_gpkg=None,
                           progress=SILENT) -> CalibrationResult:
    """Read the scenes, solve (by detection, or from hand correspondences),
    write the extrinsics JSON and the optional overlay PNG; with
    ``session_gpkg`` also store the result as the session's ``lidar_to_camera``
    calibration row (replacing an older one). ``input_path`` None: the
    session's recording folder."""
    from ..progress import UserError
    if not input_path:
        if not session_gpkg:
            raise UserError("Give the LiDAR scan or calibration folder (INPUT), or a session whose "
                            "recording holds the calibration scenes.")
        input_path = recording_of_session(session_gpkg)
    if session_gpkg:
        from .. import session
        session.open_session(session_gpkg)   # a bad session is refused before the solve
    inputs = load_inputs(input_path, image=image, intrinsics=intrinsics, side_m=side_m,
                         need_reflectivity=correspondences is None)
    if correspondences:
        obj, px = read_correspondences(correspondences)
        result = solve_pnp(obj, px, inputs.K, dist)
        result.method = HAND_METHOD
    else:
        scenes = [(s["xyz"], s["reflectivity"], im) for s, im in zip(inputs.scans, inputs.images)]
        result = calibrate_from_scenes(scenes, inputs.K, dist, inputs.side_m, progress=progress.sub(0, 0.9))
    extra = {"side_m": inputs.side_m, "scenes_files": [[str(a), str(b)] for a, b in inputs.pairs]}
    write_extrinsics(output_json, result, extra)
    if overlay_png:
        write_overlay(overlay_png, inputs.images[0], inputs.scans[0]["xyz"], result)
    if session_gpkg:
        from .. import session
        progress(0.95, "storing the calibration in the session")
        session.update_session(session_gpkg, calibration=[session_calibration_row(result, extra)])
    progress(1.0, "done")
    return result


__all__ = ["CalibrationResult", "ImageTarget", "LidarTarget", "PlaneModel", "calibrate_from_scenes",
           "calibrate_lidar_camera", "detect_target_image", "detect_target_lidar", "load_inputs",
           "order_corners_lidar", "overlay_image", "parse_intrinsics", "read_correspondences",
           "recording_of_session", "refine_with_planes", "rotation_error_deg", "session_calibration_row",
           "solve_pnp", "write_extrinsics", "write_overlay"]
