"""GIS-output figures (issue 5): street2gis raster_to_polygons against
Debian's ``gdal_polygonize.py`` (a subprocess, same run, same 4096 x 4096
class raster, GeoPackage output both).

``gdal_polygonize.py`` only traces, so three lines compare like with like:
the full pipeline (blur, threshold, morphology, sieve, trace, simplify, area
filter, write), the pipeline with every filter off (trace + write only), and
the tracing step alone from the full run's timings."""
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np

SIZE = 4096


def mosaic_raster(path, size=SIZE, seeds=(21, 22, 23, 24)):
    """A size x size class raster tiled from simulated worlds (flipped so the
    seams join), georeferenced like the first world."""
    import rasterio
    from rasterio.crs import CRS
    from rasterio.transform import Affine
    from street2gis.algorithms.simulation.world import generate_world
    worlds = [generate_world(s) for s in seeds]
    h, w = worlds[0].ground_class.shape
    rows = []
    k = 0
    for r in range(-(-size // h)):
        row = []
        for c in range(-(-size // w)):
            g = worlds[k % len(worlds)].ground_class
            k += 1
            g = g[:, ::-1] if c % 2 else g
            g = g[::-1] if r % 2 else g
            row.append(g[:h, :w])
        rows.append(np.hstack(row))
    data = np.vstack(rows)[:size, :size].astype(np.uint8)
    w0 = worlds[0]
    with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=1, dtype="uint8",
                       crs=CRS.from_epsg(w0.crs_epsg), transform=Affine.from_gdal(*w0.transform),
                       nodata=255, tiled=True, compress="deflate") as dst:
        dst.write(data, 1)
    return path


def _gdal_polygonize(src, out):
    if os.path.exists(out):
        os.remove(out)
    exe = shutil.which("gdal_polygonize.py") or "/usr/bin/gdal_polygonize.py"
    t = time.perf_counter()
    subprocess.run([exe, "-q", src, "-f", "GPKG", out, "traced", "code"], check=True,
                   capture_output=True)
    return time.perf_counter() - t


def time_polygonize(repeat=2):
    from osgeo import ogr
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    tmp = tempfile.mkdtemp(prefix="s2g-bench-gis-")
    try:
        src = mosaic_raster(os.path.join(tmp, "classes4096.tif"))
        gdal_t, full_t, bare_t, trace_t = [], [], [], []
        stats = bare = None
        for _ in range(repeat):
            gdal_t.append(_gdal_polygonize(src, os.path.join(tmp, "gdal.gpkg")))
            t = time.perf_counter()
            stats = raster_to_polygons(class_raster_path=src, output_path=os.path.join(tmp, "ours.gpkg"))
            full_t.append(time.perf_counter() - t)
            trace_t.append(stats.timings["trace"])
            t = time.perf_counter()
            bare = raster_to_polygons(class_raster_path=src, output_path=os.path.join(tmp, "bare.gpkg"),
                                      classes=[0, 1, 2, 3, 4, 5],
                                      smooth_sigma_px=0, min_area_m2=0, simplify_m=0,
                                      closing_px=0, opening_px=0)
            bare_t.append(time.perf_counter() - t)
        ds = ogr.Open(os.path.join(tmp, "gdal.gpkg"))
        n_gdal = ds.GetLayer(0).GetFeatureCount()
        ds = None
        return dict(gdal=min(gdal_t), full=min(full_t), bare=min(bare_t), trace=min(trace_t),
                    n_gdal=n_gdal, n_full=stats.n_polygons, n_bare=bare.n_polygons,
                    timings=stats.timings)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# Sidewalk network worlds (issue 13): never used in training (seeds >= 1000) or tuning (the network's
# settings were set on grid seed 21's truth raster only). Helsinki: the evaluation areas of the extract
# (mix_worlds.HELSINKI_EVAL_AREAS, the seeds of street2gis_evaluation.EVAL_WORLDS), which no model was
# trained on (a window across areas 2-5 until 2026-12-25: half of it was training areas).
HELSINKI = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "layouts",
                        "helsinki-centre.osm.pbf")


def _helsinki_eval_worlds():
    from street2gis.algorithms.simulation.mix_worlds import helsinki_area
    from street2gis.algorithms.simulation.street2gis_evaluation import EVAL_WORLDS
    return tuple((f"helsinki-a{area}-s{seed}", "layout", seed, helsinki_area(area))
                 for city, seed, area in EVAL_WORLDS if city == "helsinki")


NETWORK_WORLDS = (("grid-s25", "grid", 25, None), ("grid-s26", "grid", 26, None),
                  ("irregular-s35", "irregular", 35, None))


def network_world(kind, seed, extent, loop_m=400.0):
    """(world, loop) of one network world."""
    from street2gis.algorithms.simulation.world import choose_loop, generate_world, layout_world, read_layout
    if kind == "layout":
        from street2gis.algorithms.simulation.route import plan_route
        layout = read_layout(HELSINKI, extent=extent, seed=seed)
        world = layout_world(layout, seed=seed)
        loop = plan_route(world=world, walkways=layout.walkways, route_path="", length_m=loop_m,
                          direction="clockwise")
        return world, np.asarray(loop)[:, :2]
    world = generate_world(seed, irregular=kind == "irregular")
    return world, choose_loop(world, loop_m)


def frames_on_loop(world, loop, folder, season="summer", spacing_m=4.0, hfov=90.0, size=256):
    """Street frames every ``spacing_m`` along ``loop`` in both directions, as PNGs in ``folder``
    (as street2gis_evaluation.simulated_frames does for a grid-city seed)."""
    import cv2
    from pyproj import Transformer
    from street2gis.algorithms.camera.projection import intrinsics_from_fov
    from street2gis.algorithms.simulation.orthophoto import surface_albedo
    from street2gis.algorithms.simulation.render import CameraIntrinsics, render_camera
    from street2gis.algorithms.street2gis.frames import Frame
    from street2gis.algorithms.simulation.street2gis_evaluation import loop_poses
    albedo = surface_albedo(world, season)
    k = CameraIntrinsics.from_fov(size, size, hfov)
    to_wgs = Transformer.from_crs(world.crs_epsg, 4326, always_xy=True)
    os.makedirs(folder, exist_ok=True)
    frames = []
    for x, y, heading, _t in loop_poses(loop, spacing_m):
        f = render_camera(world, albedo, x, y, 1.2, heading, k)
        name = os.path.join(folder, f"{len(frames):05d}.png")
        cv2.imwrite(name, f.rgb[:, :, ::-1])
        lon, lat = to_wgs.transform(x, y)
        frames.append(Frame(name, lon, lat, heading, intrinsics_from_fov(size, size, hfov),
                            name=os.path.basename(name)))
    return frames


def score_network_world(name, kind, seed, extent, with_street_to_gis=True, margin_m=3.0):
    """The network of the truth raster on the output grid (the method's ceiling) and of
    street_to_gis's class raster, each against the reference centrelines of the world's truth."""
    import rasterio
    from rasterio.enums import Resampling
    from rasterio.transform import Affine
    from rasterio.warp import reproject
    from street2gis.algorithms.gis import sidewalk_network as sn
    from street2gis.algorithms.simulation.world_files import write_world
    from street2gis.algorithms.street2gis.pipeline import street_to_gis
    tmp = tempfile.mkdtemp(prefix=f"s2g-network-{name}-")
    try:
        world, loop = network_world(kind, seed, extent)
        fine = Affine.from_gdal(*world.transform)
        crs = f"EPSG:{world.crs_epsg}"
        t = time.perf_counter()
        polys, cross = sn.polygons_of_classes(world.ground_class, fine)
        ref = sn.reference_network(polys, cross)
        ref_s = time.perf_counter() - t
        out = {"world": name, "reference_length_m": ref.length_m(), "reference_s": ref_s}
        # the truth on a 0.5 m grid (street_to_gis's cell), by mode: what the method can do at best
        cell = 0.5
        grid = Affine(cell, 0, fine.c, 0, -cell, fine.f)
        shape = (int(world.shape[0] * world.cell / cell), int(world.shape[1] * world.cell / cell))
        truth = np.full(shape, 255, np.uint8)
        reproject(world.ground_class, truth, src_transform=fine, src_crs=crs, dst_transform=grid, dst_crs=crs,
                  resampling=Resampling.mode, src_nodata=255, dst_nodata=255)
        t = time.perf_counter()
        net = sn.network_from_classes(truth, grid)
        out["truth_network_s"] = time.perf_counter() - t
        out["truth"] = sn.score_network(net, ref, 1.0, sn.within_mask(truth != 255, grid, margin_m))
        out["truth"]["crosswalks_joined"] = sn.crosswalks_joined(net)
        if with_street_to_gis:
            paths = write_world(world, os.path.join(tmp, "world"), "summer")
            frames = frames_on_loop(world, loop, os.path.join(tmp, "frames"))
            r = street_to_gis(frames=frames, orthophoto=paths["orthophoto"],
                              output_classes=os.path.join(tmp, "out", "classes.tif"),
                              output_sidewalk_network=os.path.join(tmp, "out", "network.gpkg"))
            with rasterio.open(r.classes) as ds:
                mapped = ds.read(1) != 255
                transform = ds.transform
            got = sn.read_network(r.sidewalk_network)
            out["street_to_gis"] = sn.score_network(got, ref, 1.0, sn.within_mask(mapped, transform, margin_m))
            out["street_to_gis"]["crosswalks_joined"] = sn.crosswalks_joined(got)
            out["street_to_gis"]["frames"] = r.frames_mapped
            # how well the class raster itself got the sidewalks and crosswalks (what the network follows)
            from street2gis.algorithms.gis.metrics import class_scores
            from street2gis.algorithms.simulation.street2gis_evaluation import reference_on_grid
            pred, refc, _ = reference_on_grid(paths["classes"], r.classes)
            cs = class_scores(pred, refc, (1, 2, 3, 4, 5))
            out["street_to_gis"]["class_iou"] = {n: c["iou"] for n, c in cs["classes"].items()}
            # the truth network over the same mapped area, for comparison
            out["truth_mapped_area"] = sn.score_network(net, ref, 1.0, sn.within_mask(mapped, transform, margin_m))
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def network_figures(worlds=None, with_street_to_gis=True):
    from bench.common import Figure
    worlds = NETWORK_WORLDS + _helsinki_eval_worlds() if worlds is None else worlds
    results = [score_network_world(*w, with_street_to_gis=with_street_to_gis) for w in worlds]
    figs = []
    for source in ("truth", "street_to_gis") if with_street_to_gis else ("truth",):
        label = "truth raster (ceiling)" if source == "truth" else "street_to_gis output"
        for r in results:
            s = r[source]
            figs.append(Figure(f"sidewalk network {r['world']}, {label}: length recall within 1 m "
                               f"(precision {s['precision']:.3f}, median width error {s['width_error_median_m']:.2f} m, "
                               f"{s['network_length_m']:.0f} m of lines vs {s['reference_length_m']:.0f} m reference, "
                               f"{s['parts']} part(s), crosswalks joined {s['crosswalks_joined']})",
                               s["recall"], "", target=">= 0.90 recall and precision, width error <= 0.3 m",
                               lower_is_better=False))
        worst = min(results, key=lambda r: min(r[source]["recall"], r[source]["precision"]))
        ws = worst[source]
        figs.append(Figure(f"sidewalk network, {label}, worst world {worst['world']}: min(recall, precision)",
                           min(ws["recall"], ws["precision"]), "", target=">= 0.90", lower_is_better=False))
        figs.append(Figure(f"sidewalk network, {label}, worst median width error "
                           f"({max(results, key=lambda r: r[source]['width_error_median_m'])['world']})",
                           max(r[source]["width_error_median_m"] for r in results), "m", target="<= 0.3 m"))
    network_figures.results = results
    return figs


def run():
    from bench.common import Figure
    r = time_polygonize()
    t = r["timings"]
    steps = ", ".join(f"{k} {v:.2f} s" for k, v in t.items() if k != "total")
    return [
        Figure(f"raster_to_polygons 4096x4096, full pipeline ({r['n_full']} polygons; {steps})",
               r["full"], "s", f"gdal_polygonize.py ({r['n_gdal']} polygons)", r["gdal"],
               target="<= 1.2x gdal_polygonize.py"),
        Figure(f"raster_to_polygons 4096x4096, filters off: trace + write ({r['n_bare']} polygons)",
               r["bare"], "s", "gdal_polygonize.py", r["gdal"], target="<= 1.2x gdal_polygonize.py"),
        Figure("raster_to_polygons 4096x4096, tracing step alone (smoothed labels, to memory)",
               r["trace"], "s", "gdal_polygonize.py", r["gdal"]),
    ] + network_figures()


if __name__ == "__main__":
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / ".build" / "pkg"))
    sys.path.insert(0, str(root))
    if sys.argv[1:] == ["network"]:
        import json
        for fig in network_figures():
            print(fig.line())
        print(json.dumps(network_figures.results, indent=1, default=str))
    else:
        for fig in run():
            print(fig.line())
