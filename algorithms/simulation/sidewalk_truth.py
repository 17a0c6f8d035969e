"""The truth of a simulated session for segment_sidewalks (algorithms/
sidewalks): its ``world`` folder beside the recording, with the per-frame
class labels of the cameras (``truth/camera``, ``truth/stereo_left``); the
LiDAR's labels are rendered again from the world (the same seed, traffic and
pose at the scan's time), since the recording keeps none. Polygons are scored
on the world's class raster (``classes.tif``: sidewalk and crosswalk cells)
within ``CORRIDOR_M`` of the true route."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..progress import UserError
from ..sidewalks.masks import walkable

CORRIDOR_M = 15.0


class SimulatedTruth:
    """The world a simulated session was recorded in, or None (``of``) for a real one."""

    def __init__(self, world_dir: Path, truth: dict, recording: Path):
        self.world_dir, self.truth, self.recording = world_dir, truth, recording
        self._scene = None

    @classmethod
    def of(cls, gpkg):
        from .. import session as S
        try:
            rec = Path(S.read_info(gpkg).get("recording") or "")
        except UserError:
            return None
        world = rec.parent / "world"
        path = world / "truth.json"
        if not rec.name or not path.is_file():
            return None
        try:
            truth = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return cls(world, truth, rec)

    def name(self):
        o = self.truth.get("options", {})
        return (f"seed {self.truth.get('seed')}, {'irregular' if o.get('irregular') else 'grid'} city, "
                f"traffic {o.get('traffic', 'none')}, camera effects {'on' if o.get('camera_effects') else 'off'}, "
                f"{o.get('season', '')}")

    def camera_labels(self, sensor, image_path):
        """Walkable truth of a camera frame (None when the world keeps no labels for it)."""
        import cv2
        folder = self.world_dir / "truth" / ("stereo_left" if sensor == "stereo" else "camera")
        path = folder / f"{Path(image_path).stem}_labels.png"
        labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        return None if labels is None else walkable(labels)

    def lidar_labels(self, scan_index):
        """Walkable truth of LiDAR scan ``scan_index`` (None where it cannot be rendered again)."""
        frames = self.truth.get("frames_lidar") or []
        o = self.truth.get("options", {})
        if scan_index >= len(frames) or o.get("layout"):
            return None
        if self._scene is None:
            self._scene = self._build_scene()
        f = frames[scan_index]
        from .recording import beam_altitudes
        scan = self._scene.scan(np.array([f["x"], f["y"], f["z"]]), f["heading_deg"],
                                beam_altitudes(int(o.get("lidar_beams", 64))), int(o.get("lidar_columns", 1024)),
                                f["t"])
        return walkable(scan.labels)

    def _build_scene(self):
        from .realism import build_scene
        from .route import plan_route
        from .world import generate_world
        o = self.truth["options"]
        world = generate_world(int(self.truth["seed"]), irregular=bool(o.get("irregular")))
        route = plan_route(world=world, walkways=[], route_path="", length_m=float(o["route_length_m"]),
                           direction=o.get("direction", "both"))
        return build_scene(world, seed=int(self.truth["seed"]), traffic=o.get("traffic", "none"),
                           furniture=bool(o.get("furniture")), orthophoto_changes=float(o.get("orthophoto_changes", 0)),
                           camera_effects=bool(o.get("camera_effects")), route_xy=route)

    def polygon_iou(self, polygons_gpkg, corridor_m=CORRIDOR_M, coverage=None):
        """IoU of the walkable polygons with the world's sidewalks and crosswalks within
        ``corridor_m`` of the true route (on the world's class raster), and its parts; with
        ``coverage`` (segment_sidewalks' coverage GeoTIFF) also the share of that reference
        that any frame saw."""
        import rasterio
        from rasterio import features
        from shapely import wkb
        from shapely.geometry import LineString
        from shapely.ops import transform as shp_transform
        from pyproj import CRS, Transformer
        from ..geopackage import ogr_modules
        with rasterio.open(self.world_dir / "classes.tif") as src:
            classes, tr, crs = src.read(1), src.transform, src.crs
        traj = self.truth["trajectory"]
        route = LineString(np.column_stack([traj["x"], traj["y"]]))
        corridor = features.rasterize([(route.buffer(corridor_m), 1)], out_shape=classes.shape, transform=tr,
                                      dtype="uint8").astype(bool)
        ogr, _ = ogr_modules()
        ds = ogr.Open(str(polygons_gpkg))
        if ds is None:
            raise UserError(f"Cannot open the polygon layer {polygons_gpkg} to score it.")
        geoms = []
        for layer in ds:
            srs = layer.GetSpatialRef()
            to_world = None
            if srs is not None and not CRS.from_wkt(srs.ExportToWkt()).equals(CRS.from_user_input(crs)):
                to_world = Transformer.from_crs(CRS.from_wkt(srs.ExportToWkt()), CRS.from_user_input(crs),
                                                always_xy=True).transform
            for feat in layer:
                g = feat.GetGeometryRef()
                if g is None:
                    continue
                shape = wkb.loads(bytes(g.ExportToWkb()))
                geoms.append(shp_transform(to_world, shape) if to_world else shape)
        ds = None
        mine = (features.rasterize([(g, 1) for g in geoms], out_shape=classes.shape, transform=tr, dtype="uint8")
                .astype(bool) if geoms else np.zeros(classes.shape, bool))
        ref = walkable(classes)
        inter = int(np.count_nonzero(mine & ref & corridor))
        union = int(np.count_nonzero((mine | ref) & corridor))
        cell_area = abs(tr.a * tr.e)
        extra = {}
        if coverage:
            from rasterio.warp import Resampling, reproject
            seen = np.zeros(classes.shape, np.float32)
            with rasterio.open(coverage) as cov:
                reproject(rasterio.band(cov, 1), seen, dst_transform=tr, dst_crs=crs, dst_nodata=0,
                          resampling=Resampling.nearest)
            refc = ref & corridor
            extra["reference_seen_share"] = float(np.count_nonzero(refc & (seen > 0)) / max(np.count_nonzero(refc), 1))
        return {**extra, "iou": inter / union if union else 1.0, "corridor_m": corridor_m,
                "reference_m2": float(np.count_nonzero(ref & corridor) * cell_area),
                "polygons_m2": float(np.count_nonzero(mine & corridor) * cell_area),
                "intersection_m2": float(inter * cell_area)}
