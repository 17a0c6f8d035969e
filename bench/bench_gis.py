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
    ]


if __name__ == "__main__":
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / ".build" / "pkg"))
    sys.path.insert(0, str(root))
    for fig in run():
        print(fig.line())
