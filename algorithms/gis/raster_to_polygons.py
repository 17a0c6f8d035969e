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

Output: one polygon layer, fields ``class`` (text), ``code`` (int),
``area_m2`` (real, the simplified polygon's area) and ``confidence`` (real, the
mean vote share in % of the polygon's cells, read from the confidence raster
``<classes>_confidence.tif`` that street_to_gis writes beside its class raster,
or the one given; NULL without one), in the raster's CRS; GeoPackage unless the path ends in ``.shp`` (ESRI Shapefile).
Written under a temporary name in the target folder and renamed into place,
with a QML style beside it (``<output>.qml``; also stored as the default style
inside a GeoPackage). An empty result (no polygon of the asked classes) is an
empty, valid layer and a warning in ``PolygonsResult.warnings``, so models and
batch runs continue; a raster with no valid pixel at all is a ``UserError``.
"""
from __future__ import annotations

import math
import os
import time
import traceback
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..atomic import atomic_file_set, atomic_write_text, scratch_path
from ..classes import CLASS_NAMES, NODATA
from ..geopackage import atomic_gpkg, gdal_exceptions, store_default_styles
from ..progress import SILENT, Progress, UserError
from ..styles import polygons_qml

BACKGROUND = 254      # internal label of valid pixels outside the asked classes
STRIP_ROWS = 1024     # rows per filtering strip (reduced to fit memory_mb)
FILTER_THREADS = 2    # strips filtered at once (OpenCV/numpy release the GIL)
SHAPEFILE_PARTS = (".shp", ".shx", ".dbf", ".prj", ".cpg", ".qpj", ".sbn", ".sbx")


# ------------------------------------------------------------------ results
@dataclass
class ClassPolygons:
    """The polygons kept of one class."""
    code: int
    polygons: int = 0
    area_m2: float = 0.0


@dataclass
class PolygonsResult:
    output: str           # the polygon file
    style: str            # its QML style, beside it
    layer: str            # the layer's name (the file's stem)
    driver: str           # "GPKG" or "ESRI Shapefile"
    crs: str              # the raster's CRS, WKT
    n_polygons: int
    classes: dict         # {class name: ClassPolygons}
    dropped_small: int    # polygons under min_area_m2 after simplification
    valid_pixels: int
    pixel_area_m2: float
    timings: dict         # seconds per step: filter, sieve, trace, simplify_write, total
    warnings: list


@dataclass(frozen=True)
class _Options:
    classes: list | None  # codes to convert, None: all present but 0
    smooth_sigma_px: float
    min_area_m2: float
    simplify_m: float
    closing_px: int
    opening_px: int
    threshold: float
    memory_mb: float
    confidence: str | None = None   # confidence raster (band 1: vote share %, nodata 255), or None


# ------------------------------------------------------------ raster input
def open_class_raster(path, what="polygons"):
    """The class raster at ``path``, opened with rasterio; a UserError when it is
    missing, unreadable, without a CRS or empty (``what``: the output that needs it)."""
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
                        f"QGIS 'Assign projection'); {what} without a CRS cannot be placed.")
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


@dataclass(frozen=True)
class _Grid:
    """The raster's grid and what a metre is on it."""
    rows: int
    cols: int
    geotransform: tuple
    crs_wkt: str
    geographic: bool
    mx: float             # metres per CRS unit along x
    my: float             # ... along y
    pixel_area_m2: float

    @classmethod
    def of(cls, ds):
        mx, my = _metres_per_unit(ds)
        return cls(rows=ds.height, cols=ds.width, geotransform=ds.transform.to_gdal(),
                   crs_wkt=ds.crs.to_wkt(), geographic=ds.crs.is_geographic, mx=mx, my=my,
                   pixel_area_m2=abs(ds.transform.a * mx * ds.transform.e * my))

    def srs(self):
        from osgeo import osr
        srs = osr.SpatialReference()
        srs.ImportFromWkt(self.crs_wkt)
        srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
        return srs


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


@dataclass(frozen=True)
class _Target:
    """The output file: GeoPackage, or ESRI Shapefile when the path ends in .shp."""
    path: str             # absolute
    layer: str            # the file's stem

    @classmethod
    def of(cls, output_path):
        path = os.path.abspath(str(output_path))
        return cls(path=path, layer=os.path.splitext(os.path.basename(path))[0])

    @property
    def shapefile(self):
        return self.path.lower().endswith(".shp")

    @property
    def driver(self):
        return "ESRI Shapefile" if self.shapefile else "GPKG"

    @property
    def style(self):
        return os.path.splitext(self.path)[0] + ".qml"

    @property
    def scratch(self):
        """Beside which the label raster goes when it does not fit in memory."""
        return os.path.join(os.path.dirname(self.path), self.layer + "_labels.tif")

    def atomic(self):
        """A temporary name renamed onto the path (every shapefile part) on success."""
        return atomic_file_set(self.path, SHAPEFILE_PARTS) if self.shapefile else atomic_gpkg(self.path)


# ------------------------------------------------------------------ steps
class _StepTimer:
    """Seconds per named step, and in all: the one place the run is timed."""

    def __init__(self):
        self._start = time.perf_counter()
        self.seconds = {}

    @contextmanager
    def step(self, name):
        t = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t

    def with_total(self):
        return dict(self.seconds, total=time.perf_counter() - self._start)


@dataclass
class _LabelRaster:
    """The filtered labels (band 1) and a mask (band 2): a GDAL dataset over a
    numpy array (``arr``) when it fits the memory budget, else over a scratch
    GeoTIFF (``arr`` None)."""
    ds: object
    arr: object = None

    def labels_out(self):
        """Where the filtering writes: the array's band 1, else the GDAL band."""
        return self.arr[0] if self.arr is not None else self.ds.GetRasterBand(1)


@contextmanager
def _label_raster(grid: _Grid, memory_mb, beside):
    """A georeferenced ``_LabelRaster``, closed (its scratch file removed) at
    the end of the block."""
    from osgeo import gdal, gdal_array
    with ExitStack() as stack:
        if grid.rows * grid.cols * 2 <= memory_mb * 2 ** 20:
            arr = np.empty((2, grid.rows, grid.cols), np.uint8)   # no copies: GDAL works on it
            labels = _LabelRaster(ds=gdal_array.OpenArray(arr), arr=arr)
        else:
            path = stack.enter_context(scratch_path(beside))
            labels = _LabelRaster(ds=gdal.GetDriverByName("GTiff").Create(
                str(path), grid.cols, grid.rows, 2, gdal.GDT_Byte,
                options=["TILED=YES", "COMPRESS=LZW", "SPARSE_OK=TRUE"]))
        try:
            labels.ds.SetGeoTransform(grid.geotransform)
            labels.ds.SetProjection(grid.crs_wkt)
            yield labels
        finally:
            labels.ds = labels.arr = None   # closed before its file is removed


@contextmanager
def _gdal_progress(progress, label):
    """A GDAL progress callback reporting to ``progress``; a cancel stops GDAL,
    whose "User terminated" error then leaves the block as ``Cancelled``."""
    def cb(fraction, _msg, _data):
        try:
            progress(fraction, label)
        except Exception:   # Cancelled: tell GDAL to stop
            return 0
        return 1
    try:
        yield cb
    except RuntimeError:
        progress.check()
        raise
    progress.check()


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


def _remove_small_regions(labels: _LabelRaster, grid: _Grid, n_valid, min_area_m2, memory_mb, progress):
    """Step 5 (sieve), then band 2 = the pixels to trace (neither nodata nor
    background)."""
    from osgeo import gdal
    lband, mband = labels.ds.GetRasterBand(1), labels.ds.GetRasterBand(2)
    # mask band, line by line: band 2 = valid (for the sieve), then = to trace
    step = max(1, int(memory_mb * 2 ** 20 // max(grid.cols * 4, 1)))
    all_valid = n_valid == grid.rows * grid.cols
    if not all_valid:
        _mask_pass(lband, mband, labels.arr, grid.rows, grid.cols, step, (NODATA,))
    sieve_px = int(math.floor(min_area_m2 / grid.pixel_area_m2)) if grid.pixel_area_m2 > 0 else 0
    with _gdal_progress(progress, "removing small regions") as callback:
        if sieve_px >= 2:
            gdal.SieveFilter(lband, None if all_valid else mband, lband, sieve_px, 4, callback=callback)
    _mask_pass(lband, mband, labels.arr, grid.rows, grid.cols, step, (NODATA, BACKGROUND))


def _trace(labels: _LabelRaster, grid: _Grid, progress):
    """Step 6: the masked labels traced into an in-memory OGR layer (field ``code``)."""
    from osgeo import gdal, ogr
    mem = ogr.GetDriverByName("Memory").CreateDataSource("traced")
    layer = mem.CreateLayer("traced", grid.srs(), ogr.wkbPolygon)
    layer.CreateField(ogr.FieldDefn("code", ogr.OFTInteger))
    with _gdal_progress(progress, "tracing polygons") as callback:
        gdal.Polygonize(labels.ds.GetRasterBand(1), labels.ds.GetRasterBand(2), layer, 0, [],
                        callback=callback)
    return mem


def _rings(g):
    """Number of rings of a (multi)polygon."""
    from osgeo import ogr
    if ogr.GT_Flatten(g.GetGeometryType()) == ogr.wkbPolygon:
        return g.GetGeometryCount()
    return sum(g.GetGeometryRef(i).GetGeometryCount() for i in range(g.GetGeometryCount()))


def _simplified(g, tol):
    """Plain Douglas-Peucker (2-3x faster), GEOS's topology-preserving variant
    wherever DP gives an invalid or empty polygon or drops a ring."""
    simple = g.Simplify(tol)
    if simple is None or simple.IsEmpty() or not simple.IsValid() or _rings(simple) != _rings(g):
        simple = g.SimplifyPreserveTopology(tol)
    return simple


@dataclass
class _Kept:
    """What step 7 wrote."""
    classes: dict = field(default_factory=dict)   # {name: ClassPolygons}
    dropped: int = 0
    n_out: int = 0


def _write_polygons(ods, traced, target: _Target, grid: _Grid, opts: _Options, warnings, progress) -> _Kept:
    """Step 7: simplify each traced polygon, drop those still under
    ``min_area_m2``, write the rest (fields class, code) as a layer of ``ods``."""
    from osgeo import ogr
    lco = ["ENCODING=UTF-8"] if target.shapefile else ["FID=fid", "SPATIAL_INDEX=YES"]
    olyr = ods.CreateLayer(target.layer, grid.srs(), ogr.wkbMultiPolygon, options=lco)
    fd = ogr.FieldDefn("class", ogr.OFTString)
    fd.SetWidth(16)
    olyr.CreateField(fd)
    olyr.CreateField(ogr.FieldDefn("code", ogr.OFTInteger))
    for name in ("area_m2", "confidence"):
        fd = ogr.FieldDefn(name, ogr.OFTReal)
        fd.SetWidth(14)
        fd.SetPrecision(2 if name == "area_m2" else 1)
        olyr.CreateField(fd)
    defn = olyr.GetLayerDefn()
    zonal = _ZonalMean.open(opts.confidence, grid, warnings)
    mx, my = grid.mx, grid.my
    tol = opts.simplify_m / ((mx + my) / 2.0)
    px_size = (abs(grid.geotransform[1]) + abs(grid.geotransform[5])) / 2.0
    if tol >= px_size:
        warnings.append(f"simplify_m={opts.simplify_m} is one pixel or more: edges may shift by up "
                        f"to a pixel; below {0.9 * px_size * (mx + my) / 2:.3g} m keeps them.")
    min_area_units = opts.min_area_m2 / (mx * my)
    kept = _Kept()
    mlyr = traced.GetLayer(0)
    total = max(mlyr.GetFeatureCount(), 1)
    olyr.StartTransaction()
    for i, feat in enumerate(mlyr):
        if i % 2000 == 0:
            progress(i / total, "simplifying and writing")
        code = feat.GetField(0)
        g = feat.GetGeometryRef()
        traced_g = g
        if tol > 0:
            g = _simplified(g, tol)
        area = g.GetArea() if g is not None else 0.0
        if g is None or g.IsEmpty() or area < min_area_units:
            kept.dropped += 1
            continue
        of = ogr.Feature(defn)
        name = CLASS_NAMES.get(code, str(code))
        of.SetField(0, name)
        of.SetField(1, int(code))
        of.SetField(2, round(area * mx * my, 2))
        mean = zonal.mean(traced_g) if zonal is not None else None
        if mean is None:
            of.SetFieldNull(3)
        else:
            of.SetField(3, round(mean, 1))
        of.SetGeometryDirectly(ogr.ForceToMultiPolygon(g))
        olyr.CreateFeature(of)
        pc = kept.classes.setdefault(name, ClassPolygons(code=int(code)))
        pc.polygons += 1
        pc.area_m2 += area * mx * my
    olyr.CommitTransaction()
    if zonal is not None:
        zonal.close()
    kept.n_out = olyr.GetFeatureCount()
    return kept


def confidence_beside(class_raster_path):
    """The confidence raster street_to_gis writes beside a class raster
    (``<stem>_confidence.tif``), or None when there is none."""
    path = os.path.splitext(os.path.abspath(str(class_raster_path)))[0] + "_confidence.tif"
    return path if os.path.isfile(path) else None


class _ZonalMean:
    """Mean of band 1 of a raster on the class raster's grid over the cells of
    a traced polygon (cell centres inside it: the traced polygons follow cell
    edges, so this is exactly the polygon's cells), nodata left out. Reads only
    the polygon's envelope."""

    def __init__(self, ds):
        self.ds = ds
        self.nodata = ds.nodata

    @classmethod
    def open(cls, path, grid: _Grid, warnings):
        if not path:
            return None
        import rasterio
        try:
            ds = rasterio.open(str(path))
        except Exception as err:  # rasterio.errors.RasterioIOError
            warnings.append(f"The confidence raster {path} cannot be read ({err}): the polygons' "
                            "confidence is left empty.")
            return None
        if (ds.height, ds.width) != (grid.rows, grid.cols) or \
                not np.allclose(ds.transform.to_gdal(), grid.geotransform, rtol=0, atol=1e-6):
            ds.close()
            warnings.append(f"The confidence raster {path} is not on the class raster's grid: the "
                            "polygons' confidence is left empty.")
            return None
        return cls(ds)

    def mean(self, g):
        from rasterio.features import geometry_mask
        from rasterio.windows import Window, from_bounds
        import json
        minx, maxx, miny, maxy = g.GetEnvelope()
        win = from_bounds(minx, miny, maxx, maxy, transform=self.ds.transform)
        c0, r0 = max(int(math.floor(win.col_off + 1e-6)), 0), max(int(math.floor(win.row_off + 1e-6)), 0)
        c1 = min(int(math.ceil(win.col_off + win.width - 1e-6)), self.ds.width)
        r1 = min(int(math.ceil(win.row_off + win.height - 1e-6)), self.ds.height)
        if c1 <= c0 or r1 <= r0:
            return None
        win = Window(c0, r0, c1 - c0, r1 - r0)
        values = self.ds.read(1, window=win)
        inside = ~geometry_mask([json.loads(g.ExportToJson())], out_shape=values.shape,
                                transform=self.ds.window_transform(win))
        if self.nodata is not None:
            inside &= values != self.nodata
        return float(values[inside].mean()) if inside.any() else None

    def close(self):
        self.ds.close()


def _write_output(path, traced, target: _Target, grid: _Grid, found, opts: _Options, warnings, progress):
    """The polygon file at ``path`` (a temporary name), with its style stored
    in a GeoPackage; returns (_Kept, the style's QML)."""
    from osgeo import ogr
    ods = ogr.GetDriverByName(target.driver).CreateDataSource(str(path))
    try:
        kept = _write_polygons(ods, traced, target, grid, opts, warnings, progress)
        qml = polygons_qml(sorted(found | {c.code for c in kept.classes.values()}) or None)
        if not target.shapefile:
            store_default_styles(ods, {target.layer: qml}, description="Street2GIS polygons")
        ods.FlushCache()
        return kept, qml
    except BaseException as err:
        # frames of the traceback hold the dataset: free them so it closes
        # before the temporary file is removed
        traceback.clear_frames(err.__traceback__)
        raise
    finally:
        ods = None   # closed before the rename


# ------------------------------------------------------------------ entry
def raster_to_polygons(class_raster_path, output_path, classes=None, smooth_sigma_px=1.0,
                       min_area_m2=2.0, simplify_m=0.2, closing_px=1, opening_px=1,
                       threshold=0.5, memory_mb=256, confidence_raster_path="auto",
                       progress: Progress = SILENT) -> PolygonsResult:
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
    ``confidence_raster_path``: the raster whose band 1 (vote share %, on the
    class raster's grid) gives each polygon's ``confidence`` (mean over its
    cells); "auto" (default) takes ``<stem>_confidence.tif`` beside the class
    raster when there is one, None leaves the field empty."""
    if confidence_raster_path == "auto":
        confidence_raster_path = confidence_beside(class_raster_path)
    opts = _Options(classes=[int(c) for c in classes] if classes else None,
                    smooth_sigma_px=smooth_sigma_px, min_area_m2=min_area_m2, simplify_m=simplify_m,
                    closing_px=closing_px, opening_px=opening_px, threshold=threshold, memory_mb=memory_mb,
                    confidence=str(confidence_raster_path) if confidence_raster_path else None)
    if smooth_sigma_px < 0 or min_area_m2 < 0 or simplify_m < 0 or closing_px < 0 or opening_px < 0:
        raise UserError("smooth_sigma_px, min_area_m2, simplify_m, closing_px and opening_px "
                        "must not be negative.")
    with gdal_exceptions():
        return _raster_to_polygons(class_raster_path, _Target.of(output_path), opts, progress)


def _raster_to_polygons(source, target: _Target, opts: _Options, progress) -> PolygonsResult:
    timer = _StepTimer()
    os.makedirs(os.path.dirname(target.path), exist_ok=True)
    warnings = []
    with ExitStack() as stack:
        src = stack.enter_context(open_class_raster(source))
        grid = _Grid.of(src)
        if grid.geographic:
            warnings.append("The raster is in a geographic CRS (degrees): areas and the "
                            "simplification tolerance are converted approximately at its centre "
                            "latitude; reproject it to a metric CRS for exact results.")
        labels = stack.enter_context(_label_raster(grid, opts.memory_mb, beside=target.scratch))
        with timer.step("filter"):
            found, n_valid = _filtered_labels(src, opts.classes, float(opts.smooth_sigma_px),
                                              int(opts.closing_px), int(opts.opening_px), opts.threshold,
                                              opts.memory_mb, labels.labels_out(), progress.sub(0.0, 0.4))
        src.close()   # the GDAL steps read only the labels
        if n_valid == 0:
            raise UserError(f"{source} has no valid pixel (everything is nodata): nothing to convert.")
        with timer.step("sieve"):
            _remove_small_regions(labels, grid, n_valid, opts.min_area_m2, opts.memory_mb,
                                  progress.sub(0.4, 0.55))
        with timer.step("trace"):
            traced = _trace(labels, grid, progress.sub(0.55, 0.8))
        with target.atomic() as tmp:
            with timer.step("simplify_write"):
                kept, qml = _write_output(tmp, traced, target, grid, found, opts, warnings,
                                          progress.sub(0.8, 0.98))
            progress.check()
    if kept.n_out == 0:
        asked = (", ".join(CLASS_NAMES.get(c, str(c)) for c in opts.classes) if opts.classes
                 else "any class but other")
        warnings.append(f"No polygon of the asked classes ({asked}) remained after filtering "
                        f"(min_area_m2={opts.min_area_m2}): the layer is empty.")
    atomic_write_text(target.style, qml)
    for w in warnings:
        progress.log("Warning: " + w)
    progress(1.0, "done")
    return PolygonsResult(output=target.path, style=target.style, layer=target.layer, driver=target.driver,
                          crs=grid.crs_wkt, n_polygons=int(kept.n_out), classes=kept.classes,
                          dropped_small=int(kept.dropped), valid_pixels=int(n_valid),
                          pixel_area_m2=grid.pixel_area_m2, timings=timer.with_total(), warnings=warnings)
