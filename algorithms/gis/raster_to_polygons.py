"""Class raster -> polygons, the thesis's conversion (METHOD.md §6 item 6).

Steps, per class:

1. **contrast stretch** — for soft rasters (float probabilities / scores), each
   band is stretched from its 2nd–98th percentile to 0..1 (percentiles from a
   decimated read of the whole raster). On a hard class raster (one integer
   band of codes) the class indicators are already 0/1, so the stretch is a
   no-op and is skipped.
2. **Gaussian blur** (``smooth_sigma_px``, OpenCV) of every class indicator.
3. **threshold to binary** — every pixel goes to the class whose smoothed
   indicator is largest. For two classes this is exactly the threshold at 0.5;
   for several it is the same rule without leaving gaps at junctions. A soft
   raster additionally needs its best score >= ``threshold`` (else background).
4. **morphological closing then opening** (elliptical kernels of radius
   ``closing_px`` / ``opening_px``, OpenCV) of each class mask; a pixel claimed
   by several classes keeps its class from step 3, a pixel claimed by none
   becomes background.
5. **small regions** — connected regions smaller than ``min_area_m2`` are merged
   into their neighbour (``gdal.SieveFilter``), so small holes are filled too.
6. **trace** connected regions (``gdal.Polygonize``, 4-connected; the same
   tracing as ``gdal_polygonize.py`` and ``rasterio.features.shapes``, called
   directly to skip rasterio's GeoJSON round trip).
7. **simplify** each polygon (Douglas–Peucker, ``simplify_m``, with GEOS's
   topology-preserving variant wherever plain DP would give an invalid or
   empty polygon or lose a ring; default 0.2 m = 0.8 px of a 0.25 m raster: it removes the
   45° pixel staircases and halves the vertices with no IoU loss, whereas a
   tolerance of one pixel or more cuts across 1-px jogs and tilts long edges —
   measured IoU −3 % at 1.0 px on the simulated world — so a warning says so) and **drop polygons** whose area is still < ``min_area_m2``.

Steps 2–4 run over strips of rows with a halo, under ``memory_mb``; the
filtered label raster goes to an in-memory GDAL dataset when it fits the
budget, else to a temporary GeoTIFF, and GDAL traces it line by line.

Output: one polygon layer, fields ``class`` (text) and ``code`` (int), in the
raster's CRS; GeoPackage unless the path ends in ``.shp`` (ESRI Shapefile).
Written under a temporary name in the target folder and renamed into place,
with a QML style beside it (``<output>.qml``; also stored as the default style
inside a GeoPackage). An empty result (no polygon of the asked classes) is an
empty, valid layer and a warning in ``stats["warnings"]``, so models and batch
runs continue; a raster with no valid pixel at all is a ``UserError``.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from ..progress import SILENT, Progress, UserError
from ..classes import CLASS_NAMES, NODATA
from ..styles import polygons_qml

BACKGROUND = 254      # internal label of valid pixels outside the asked classes
STRIP_ROWS = 1024     # rows per filtering strip (reduced to fit memory_mb)
FILTER_THREADS = 2    # strips filtered at once (OpenCV/numpy release the GIL)




# ------------------------------------------------------------ raster input
def _open_input(path):
    import rasterio
    if not os.path.exists(str(path)):
        raise UserError(f"The class raster {path} does not exist.")
    try:
        ds = rasterio.open(str(path))
    except Exception as err:  # rasterio.errors.RasterioIOError
        raise UserError(f"Cannot open {path} as a raster: {err}") from err
    if ds.crs is None:
        ds.close()
        raise UserError(f"{path} has no CRS. Assign the right one first (e.g. "
                        f"`gdal_edit.py -a_srs EPSG:3301 {os.path.basename(str(path))}` or "
                        f"QGIS 'Assign projection'); polygons without a CRS cannot be placed.")
    if ds.width == 0 or ds.height == 0:
        ds.close()
        raise UserError(f"{path} is empty (0 pixels).")
    return ds


def _metres_per_unit(ds):
    """(mx, my) metres per CRS unit, approximate for geographic CRSs."""
    if ds.crs.is_geographic:
        lat = math.radians((ds.bounds.bottom + ds.bounds.top) / 2)
        return 111_320.0 * math.cos(lat), 110_574.0
    factor = 1.0
    try:
        factor = float(ds.crs.linear_units_factor[1])
    except Exception:  # unknown units: assume metres
        pass
    return factor, factor


def _band_codes(ds, classes):
    """Soft raster: the class code of each band."""
    names = {n: c for c, n in CLASS_NAMES.items()}
    descs = [(d or "").strip().lower() for d in ds.descriptions]
    if all(d in names for d in descs):
        return [names[d] for d in descs]
    if ds.count == 1:
        if not classes or len(classes) != 1:
            raise UserError("A single-band soft (float) raster is the score of one class: "
                            "give exactly one class code in 'classes'.")
        return [int(classes[0])]
    if ds.count == len(CLASS_NAMES):
        return sorted(CLASS_NAMES)
    raise UserError(f"Cannot tell which class each of the {ds.count} bands holds: name the bands "
                    f"after the classes ({', '.join(CLASS_NAMES.values())}) or give one band per "
                    f"code 0..{len(CLASS_NAMES) - 1}.")


def _stretch_limits(ds, max_side=1024):
    """2nd/98th percentile of each band from a decimated read."""
    from rasterio.enums import Resampling
    f = max(1, int(math.ceil(max(ds.width, ds.height) / max_side)))
    arr = ds.read(out_shape=(ds.count, max(1, ds.height // f), max(1, ds.width // f)),
                  resampling=Resampling.nearest, masked=True)
    lims = []
    for b in arr:
        v = b.compressed()
        v = v[np.isfinite(v)]
        if v.size == 0:
            lims.append((0.0, 1.0))
            continue
        lo, hi = np.percentile(v, [2, 98])
        lims.append((float(lo), float(hi) if hi > lo else float(lo) + 1e-6))
    return lims


def _kernel(radius):
    import cv2
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _filter_strip(scores, codes, valid, closing_px, opening_px, threshold=None):
    """scores: smoothed indicators (uint8 0..255 or float32 0..1), one per
    entry of ``codes`` (the last may be BACKGROUND); valid: uint8 0/255 mask.
    Returns the uint8 label strip. Running maximum with OpenCV instead of
    np.argmax over a stack (5x faster, no stack in memory)."""
    import cv2
    best = scores[0].copy()
    label = np.full(best.shape, codes[0], np.uint8)
    for sc, code in zip(scores[1:], codes[1:]):
        gt = cv2.compare(sc, best, cv2.CMP_GT)
        label[gt > 0] = code
        cv2.max(best, sc, dst=best)
    if threshold is not None:
        label[best < threshold] = BACKGROUND
    label[valid == 0] = NODATA
    if closing_px <= 0 and opening_px <= 0:
        return label
    # closing then opening of each class; a pixel claimed by one class gets
    # it, by several keeps its own class (else the first), by none -> background
    claims = np.zeros(label.shape, np.uint8)
    first = np.full(label.shape, BACKGROUND, np.uint8)
    keep = np.zeros(label.shape, np.uint8)
    for code in codes:
        if code == BACKGROUND:
            continue
        own = cv2.compare(label, int(code), cv2.CMP_EQ)
        if not cv2.countNonZero(own):
            continue
        m = own
        if closing_px > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _kernel(closing_px))
        if opening_px > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _kernel(opening_px))
        cv2.bitwise_and(m, valid, dst=m)
        cv2.add(claims, cv2.bitwise_and(m, 1), dst=claims)
        free = cv2.compare(first, BACKGROUND, cv2.CMP_EQ)
        first[cv2.bitwise_and(m, free) > 0] = code
        cv2.bitwise_or(keep, cv2.bitwise_and(m, own), dst=keep)
    out = first
    out[claims == 0] = BACKGROUND
    multi = (claims > 1) & (keep > 0)
    out[multi] = label[multi]
    out[valid == 0] = NODATA
    return out


def _filtered_labels(ds, classes, sigma, closing_px, opening_px, threshold, memory_mb,
                     label_band, progress):
    """Steps 1-4 strip by strip into ``label_band`` (a GDAL band or the numpy
    array behind an in-memory dataset). Returns
    (codes found, valid pixel count)."""
    import cv2
    from rasterio.windows import Window
    hard = ds.count == 1 and np.dtype(ds.dtypes[0]).kind in "iub"
    halo = int(math.ceil(4 * sigma)) + 2 * (closing_px + opening_px) + 2
    per_row = 2 * ds.width * 4 * (ds.count + 8)        # bytes per row while filtering, 2 strips
    rows = max(64, min(STRIP_ROWS, int(memory_mb * 2 ** 20 // max(per_row, 1)) - 2 * halo))
    if hard:
        band_codes, lims = None, None
    else:
        band_codes = _band_codes(ds, classes)
        lims = _stretch_limits(ds)
    nodata = ds.nodata

    def compute(block):
        """One strip (with its halo) -> (label strip, codes found)."""
        if hard:
            lab = block
            if lab.dtype != np.uint8:
                lab = np.clip(lab, 0, 255).astype(np.uint8)
            nd = NODATA if nodata is None else int(nodata)
            valid = cv2.compare(lab, nd, cv2.CMP_NE)
            counts = np.bincount(lab.ravel(), minlength=256)
            counts[nd] = 0
            present = [int(c) for c in np.nonzero(counts)[0]]
            want = [c for c in present if (c in classes if classes else c not in (0, NODATA))]
            if not want:
                return np.where(valid > 0, BACKGROUND, NODATA).astype(np.uint8), set()
            # uint8 indicators 0/255 blurred in fixed point (OpenCV): the same
            # argmax as float32 but ~4x faster
            scores = []
            bg = valid.copy()
            for c in want:
                ind = cv2.compare(lab, c, cv2.CMP_EQ)
                bg[ind > 0] = 0
                scores.append(cv2.GaussianBlur(ind, (0, 0), sigma) if sigma > 0 else ind)
            scores.append(cv2.GaussianBlur(bg, (0, 0), sigma) if sigma > 0 else bg)
            return _filter_strip(scores, want + [BACKGROUND], valid, closing_px, opening_px), set(want)
        data = block.astype(np.float32)
        valid = np.all(np.isfinite(data), axis=0)
        if nodata is not None:
            valid &= np.all(data != nodata, axis=0)
        scores, codes = [], []
        for b, code in enumerate(band_codes):
            if classes and code not in classes:
                continue
            lo, hi = lims[b]
            sc = np.clip((np.nan_to_num(data[b]) - lo) / (hi - lo), 0, 1)   # contrast stretch
            scores.append(cv2.GaussianBlur(sc, (0, 0), sigma) if sigma > 0 else sc)
            codes.append(code)
        if not codes:
            raise UserError("None of the asked classes is a band of this soft raster.")
        label = _filter_strip(scores, codes, valid.astype(np.uint8) * 255, closing_px,
                              opening_px, threshold)
        return label, {int(c) for c in np.unique(label) if c not in (BACKGROUND, NODATA)}

    # read strips in this thread, filter them in two worker threads (OpenCV
    # and numpy release the GIL), write them in order: two strips in flight
    from concurrent.futures import ThreadPoolExecutor
    found, n_valid = set(), 0
    pending = []

    def finish(item):
        nonlocal n_valid
        fut, r0, r1, a0 = item
        label, codes = fut.result()
        found.update(codes)
        core = label[r0 - a0:r0 - a0 + (r1 - r0)]
        n_valid += int(np.count_nonzero(core != NODATA))
        if isinstance(label_band, np.ndarray):
            label_band[r0:r1] = core
        else:
            label_band.WriteArray(core, 0, r0)
        progress(r1 / ds.height, "smoothing and morphology")

    with ThreadPoolExecutor(max_workers=FILTER_THREADS) as pool:
        try:
            for r0 in range(0, ds.height, rows):
                progress.check()
                r1 = min(ds.height, r0 + rows)
                a0, a1 = max(0, r0 - halo), min(ds.height, r1 + halo)
                win = Window(0, a0, ds.width, a1 - a0)
                block = ds.read(1, window=win) if hard else ds.read(window=win)
                pending.append((pool.submit(compute, block), r0, r1, a0))
                if len(pending) >= 2:
                    finish(pending.pop(0))
            while pending:
                finish(pending.pop(0))
        finally:
            for item in pending:
                item[0].cancel()
    return found, n_valid


# ------------------------------------------------------------------ output
def _tmp_path(path):
    folder, name = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, f".{stem}.tmp{os.getpid()}{ext}")


SHP_EXTS = (".shp", ".shx", ".dbf", ".prj", ".cpg", ".qpj", ".sbn", ".sbx")


def _remove_quiet(paths):
    for p in paths:
        try:
            os.remove(p)
        except FileNotFoundError:
            pass


def _sidecars(path):
    stem = os.path.splitext(path)[0]
    return [stem + e for e in SHP_EXTS]


def _gdal_progress(progress, label):
    def cb(fraction, _msg, _data):
        try:
            progress(fraction, label)
        except Exception:   # Cancelled: tell GDAL to stop
            return 0
        return 1
    return cb


def raster_to_polygons(class_raster_path, output_path, classes=None, smooth_sigma_px=1.0,
                       min_area_m2=2.0, simplify_m=0.2, closing_px=1, opening_px=1,
                       threshold=0.5, memory_mb=256, progress: Progress = SILENT) -> dict:
    """Convert a class raster (contract 4) to one polygon layer.

    ``class_raster_path``: a hard class raster (one integer band of codes,
    nodata 255) or a soft one (float bands of class scores). ``output_path``:
    ``.gpkg`` (default) or ``.shp``. ``classes``: codes to convert (default
    all present except 0 and nodata). ``smooth_sigma_px``: Gaussian sigma in
    pixels (0: none). ``min_area_m2``: smallest polygon kept, m².
    ``simplify_m``: simplification tolerance, metres (0: none).
    ``closing_px``/``opening_px``: morphology radii in pixels (0: none).
    ``threshold``: smallest score a soft raster's pixel needs (ignored for
    hard rasters). ``memory_mb``: budget for the filtering strips.

    Returns stats: output, style, layer, driver, crs, n_polygons, per-class
    ``classes`` {name: {code, polygons, area_m2}}, dropped_small, valid_pixels,
    seconds per step (``timings``), ``warnings``."""
    from osgeo import gdal, ogr
    # GDAL/OGR exceptions on for this call only (the process-wide switch is
    # shared with QGIS and other code): restored on the way out
    was = (gdal.GetUseExceptions(), ogr.GetUseExceptions())
    gdal.UseExceptions()
    ogr.UseExceptions()
    try:
        return _raster_to_polygons(class_raster_path, output_path, classes, smooth_sigma_px,
                                   min_area_m2, simplify_m, closing_px, opening_px, threshold,
                                   memory_mb, progress)
    finally:
        if not was[1]:          # in the reverse order of switching on
            ogr.DontUseExceptions()
        if not was[0]:
            gdal.DontUseExceptions()


def _raster_to_polygons(class_raster_path, output_path, classes, smooth_sigma_px, min_area_m2,
                        simplify_m, closing_px, opening_px, threshold, memory_mb, progress):
    from osgeo import gdal, ogr, osr
    t_start = time.perf_counter()
    timings = {}
    classes = [int(c) for c in classes] if classes else None
    if smooth_sigma_px < 0 or min_area_m2 < 0 or simplify_m < 0 or closing_px < 0 or opening_px < 0:
        raise UserError("smooth_sigma_px, min_area_m2, simplify_m, closing_px and opening_px "
                        "must not be negative.")
    output_path = os.path.abspath(str(output_path))
    out_dir = os.path.dirname(output_path)
    if not os.path.isdir(out_dir):
        os.makedirs(out_dir, exist_ok=True)
    shp = output_path.lower().endswith(".shp")
    driver_name = "ESRI Shapefile" if shp else "GPKG"
    layer_name = os.path.splitext(os.path.basename(output_path))[0]
    warnings = []

    src = _open_input(class_raster_path)
    label_tmp = arr = lds = None
    try:
        mx, my = _metres_per_unit(src)
        px_area_m2 = abs(src.transform.a * mx * src.transform.e * my)
        if src.crs.is_geographic:
            warnings.append("The raster is in a geographic CRS (degrees): areas and the "
                            "simplification tolerance are converted approximately at its centre "
                            "latitude; reproject it to a metric CRS for exact results.")
        crs_wkt = src.crs.to_wkt()
        gt = src.transform.to_gdal()
        rows, cols = src.height, src.width
        # label raster: in memory when it fits the budget, else a temp GeoTIFF
        if rows * cols * 2 <= memory_mb * 2 ** 20:
            # a MEM dataset over a numpy array (no copies): band 1 labels, band 2 mask
            from osgeo import gdal_array
            arr = np.empty((2, rows, cols), np.uint8)
            lds = gdal_array.OpenArray(arr)
        else:
            label_tmp = _tmp_path(os.path.join(out_dir, layer_name + "_labels.tif"))
            lds = gdal.GetDriverByName("GTiff").Create(
                label_tmp, cols, rows, 2, gdal.GDT_Byte,
                options=["TILED=YES", "COMPRESS=LZW", "SPARSE_OK=TRUE"])
        lds.SetGeoTransform(gt)
        lds.SetProjection(crs_wkt)
        t = time.perf_counter()
        found, n_valid = _filtered_labels(src, classes, float(smooth_sigma_px), int(closing_px),
                                          int(opening_px), threshold, memory_mb,
                                          arr[0] if arr is not None else lds.GetRasterBand(1),
                                          progress.sub(0.0, 0.4))
        timings["filter"] = time.perf_counter() - t
    except BaseException:
        lds = arr = None
        if label_tmp:
            _remove_quiet([label_tmp])
        raise
    finally:
        src.close()
    tmp = _tmp_path(output_path)
    try:
        if n_valid == 0:
            raise UserError(f"{class_raster_path} has no valid pixel (everything is nodata): "
                            f"nothing to convert.")
        lband = lds.GetRasterBand(1)
        mband = lds.GetRasterBand(2)
        # mask bands, line by line: band 2 = valid (for the sieve), then = to trace
        step = max(1, int(memory_mb * 2 ** 20 // max(cols * 4, 1)))
        all_valid = n_valid == rows * cols
        if not all_valid:
            _mask_pass(lband, mband, arr, rows, cols, step, (NODATA,))
        t = time.perf_counter()
        sieve_px = int(math.floor(min_area_m2 / px_area_m2)) if px_area_m2 > 0 else 0
        if sieve_px >= 2:
            gdal.SieveFilter(lband, None if all_valid else mband, lband, sieve_px, 4,
                             callback=_gdal_progress(progress.sub(0.4, 0.55), "removing small regions"))
        progress.check()
        timings["sieve"] = time.perf_counter() - t
        _mask_pass(lband, mband, arr, rows, cols, step, (NODATA, BACKGROUND))

        # trace into a memory layer
        t = time.perf_counter()
        srs = osr.SpatialReference()
        srs.ImportFromWkt(crs_wkt)
        srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
        mem = ogr.GetDriverByName("Memory").CreateDataSource("traced")
        mlyr = mem.CreateLayer("traced", srs, ogr.wkbPolygon)
        mlyr.CreateField(ogr.FieldDefn("code", ogr.OFTInteger))
        gdal.Polygonize(lband, mband, mlyr, 0, [],
                        callback=_gdal_progress(progress.sub(0.55, 0.8), "tracing polygons"))
        progress.check()
        timings["trace"] = time.perf_counter() - t

        # simplify, drop small, write
        t = time.perf_counter()
        drv = ogr.GetDriverByName(driver_name)
        if shp:
            _remove_quiet(_sidecars(tmp))
        else:
            _remove_quiet([tmp])
        ods = drv.CreateDataSource(tmp)
        lco = ["ENCODING=UTF-8"] if shp else ["FID=fid", "SPATIAL_INDEX=YES"]
        olyr = ods.CreateLayer(layer_name, srs, ogr.wkbMultiPolygon, options=lco)
        fd = ogr.FieldDefn("class", ogr.OFTString)
        fd.SetWidth(16)
        olyr.CreateField(fd)
        olyr.CreateField(ogr.FieldDefn("code", ogr.OFTInteger))
        defn = olyr.GetLayerDefn()
        tol = simplify_m / ((mx + my) / 2.0)
        px_size = (abs(gt[1]) + abs(gt[5])) / 2.0
        if tol >= px_size:
            warnings.append(f"simplify_m={simplify_m} is one pixel or more: edges may shift by up "
                            f"to a pixel; below {0.9 * px_size * (mx + my) / 2:.3g} m keeps them.")
        min_area_units = min_area_m2 / (mx * my)
        per_class, dropped = {}, 0
        total = max(mlyr.GetFeatureCount(), 1)
        olyr.StartTransaction()
        for i, feat in enumerate(mlyr):
            if i % 2000 == 0:
                progress.sub(0.8, 0.98)(i / total, "simplifying and writing")
            code = feat.GetField(0)
            g = feat.GetGeometryRef()
            if tol > 0:
                # plain Douglas-Peucker (2-3x faster), GEOS's topology-preserving
                # variant wherever DP gives an invalid or empty polygon or drops a ring
                simple = g.Simplify(tol)
                if (simple is None or simple.IsEmpty() or not simple.IsValid()
                        or _rings(simple) != _rings(g)):
                    simple = g.SimplifyPreserveTopology(tol)
                g = simple
            area = g.GetArea() if g is not None else 0.0
            if g is None or g.IsEmpty() or area < min_area_units:
                dropped += 1
                continue
            of = ogr.Feature(defn)
            name = CLASS_NAMES.get(code, str(code))
            of.SetField(0, name)
            of.SetField(1, int(code))
            of.SetGeometryDirectly(ogr.ForceToMultiPolygon(g))
            olyr.CreateFeature(of)
            pc = per_class.setdefault(name, dict(code=int(code), polygons=0, area_m2=0.0))
            pc["polygons"] += 1
            pc["area_m2"] += area * mx * my
        olyr.CommitTransaction()
        n_out = olyr.GetFeatureCount()
        qml = polygons_qml(sorted(found | {v["code"] for v in per_class.values()}) or None)
        if not shp:
            _store_gpkg_style(ods, layer_name, qml)
        ods.FlushCache()
        olyr = ods = None
        mlyr = mem = None
        timings["simplify_write"] = time.perf_counter() - t
        progress.check()
        if n_out == 0:
            warnings.append(f"No polygon of the asked classes "
                            f"({', '.join(CLASS_NAMES.get(c, str(c)) for c in classes) if classes else 'any class but other'}) "
                            f"remained after filtering (min_area_m2={min_area_m2}): the layer is empty.")
        # commit: rename into place
        if shp:
            _remove_quiet(_sidecars(output_path))
            stem_tmp, stem_out = os.path.splitext(tmp)[0], os.path.splitext(output_path)[0]
            for ext in SHP_EXTS:
                if os.path.exists(stem_tmp + ext):
                    os.replace(stem_tmp + ext, stem_out + ext)
        else:
            os.replace(tmp, output_path)
    except BaseException:
        olyr = ods = None
        _remove_quiet(_sidecars(tmp) if shp else [tmp, tmp + "-journal", tmp + "-wal", tmp + "-shm"])
        raise
    finally:
        lds = arr = None
        if label_tmp:
            _remove_quiet([label_tmp])
    style = os.path.splitext(output_path)[0] + ".qml"
    _write_text(style, qml)
    for w in warnings:
        progress.log("Warning: " + w)
    progress(1.0, "done")
    timings["total"] = time.perf_counter() - t_start
    return dict(output=output_path, style=style, layer=layer_name, driver=driver_name,
                crs=crs_wkt, n_polygons=int(n_out), classes=per_class, dropped_small=int(dropped),
                valid_pixels=int(n_valid), pixel_area_m2=px_area_m2, timings=timings,
                warnings=warnings)


def _rings(g):
    """Number of rings of a (multi)polygon."""
    from osgeo import ogr
    if ogr.GT_Flatten(g.GetGeometryType()) == ogr.wkbPolygon:
        return g.GetGeometryCount()
    return sum(g.GetGeometryRef(i).GetGeometryCount() for i in range(g.GetGeometryCount()))


def _mask_pass(lband, mband, arr, rows, cols, step, excluded):
    """Mask band = 1 where the label is not in ``excluded``, strip by strip
    (or on the numpy array behind an in-memory dataset)."""
    import cv2
    for r0 in range(0, rows, step):
        n = min(step, rows - r0)
        lab = arr[0, r0:r0 + n] if arr is not None else lband.ReadAsArray(0, r0, cols, n)
        m = cv2.compare(lab, excluded[0], cv2.CMP_NE)
        for e in excluded[1:]:
            cv2.bitwise_and(m, cv2.compare(lab, e, cv2.CMP_NE), dst=m)
        m = cv2.bitwise_and(m, 1)
        if arr is not None:
            arr[1, r0:r0 + n] = m
        else:
            mband.WriteArray(m, 0, r0)


def _write_text(path, text):
    tmp = _tmp_path(path)
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _store_gpkg_style(ds, layer_name, qml):
    """The QML as the layer's default style (the layer_styles table QGIS reads)."""
    from ..simulation.world_files import _add_features, _create_layer
    from osgeo import ogr
    rows = [dict(f_table_catalog="", f_table_schema="", f_table_name=layer_name,
                 f_geometry_column="geom", styleName=layer_name, styleQML=qml, styleSLD="",
                 useAsDefault=1, description="Street2GIS polygons", owner="", ui="",
                 update_time=(2000, 1, 1, 0, 0, 0, 0))]
    lyr, keys, types = _create_layer(ds, "layer_styles", ogr.wkbNone, None, rows,
                                     force_types={"update_time": ogr.OFTDateTime})
    _add_features(lyr, keys, types, rows, [None])
