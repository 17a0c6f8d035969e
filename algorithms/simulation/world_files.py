"""Write the simulated world as GIS files: the orthophoto, the class and height
rasters (GeoTIFF, overviews, CRS + geotransform) and the reference vector
layers (one GeoPackage), each with a QGIS style beside it.

Every file is written under a temporary name in the same folder and renamed
into place when complete, so a failure never leaves a half-written file.
"""
from __future__ import annotations

import os

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.enums import Resampling
from rasterio.transform import Affine
from shapely.geometry import MultiPolygon

from ..styles import classes_qml, heights_qml, layer_styles
from .orthophoto import orthophoto
from ..classes import CLASS_CODES, CLASS_COLORS, NODATA, REFERENCE_CLASSES
from .world_model import World

HEIGHT_NODATA = -9999.0
POLYGON_LAYERS = REFERENCE_CLASSES  # the reference GeoPackage's polygon layers


# -------------------------------------------------------------- helpers
def _tmp(path):
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, f".{stem}.tmp{os.getpid()}{ext}")


def _commit(tmp, path):
    os.replace(tmp, path)
    return path


def _discard(tmp):
    for p in (tmp, tmp + "-journal", tmp + "-wal", tmp + "-shm"):
        if os.path.exists(p):
            os.remove(p)


def _overview_factors(shape, smallest=128):
    out, f = [], 2
    while min(shape) // f >= smallest:
        out.append(f)
        f *= 2
    return out


def _write_text(path, text):
    tmp = _tmp(path)
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        return _commit(tmp, path)
    except BaseException:
        _discard(tmp)
        raise


def _write_raster(path, data, world, nodata=None, resampling=Resampling.average,
                  colormap=None, photometric=None, description=None):
    """One GeoTIFF (bands first), tiled, DEFLATE, internal overviews."""
    data = data if data.ndim == 3 else data[None]
    count, rows, cols = data.shape
    dtype = data.dtype
    profile = dict(driver="GTiff", width=cols, height=rows, count=count, dtype=dtype.name,
                   crs=CRS.from_epsg(world.crs_epsg),
                   transform=Affine.from_gdal(*world.transform), tiled=True,
                   blockxsize=256, blockysize=256, compress="deflate",
                   predictor=3 if dtype.kind == "f" else 2, interleave="pixel")
    if nodata is not None:
        profile["nodata"] = nodata
    if photometric:
        profile["photometric"] = photometric
    tmp = _tmp(path)
    try:
        # No .aux.xml side files: everything needed lives in the TIFF.
        with rasterio.Env(GDAL_PAM_ENABLED="NO", COMPRESS_OVERVIEW="DEFLATE"):
            with rasterio.open(tmp, "w", **profile) as dst:
                dst.write(data)
                if colormap:
                    dst.write_colormap(1, colormap)
                if description:
                    for b in range(count):
                        dst.set_band_description(b + 1, description[b] if isinstance(description, (list, tuple)) else description)
            factors = _overview_factors((rows, cols))
            if factors:
                with rasterio.open(tmp, "r+") as dst:
                    dst.build_overviews(factors, resampling)
                    dst.update_tags(ns="rio_overview", resampling=resampling.name)
        return _commit(tmp, path)
    except BaseException:
        _discard(tmp)
        raise


# ------------------------------------------------------------ GeoPackage
def _field_type(values):
    from osgeo import ogr
    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, (bool, np.bool_)) for v in vals):
        return ogr.OFTInteger
    if vals and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
        return ogr.OFTInteger
    if vals and all(isinstance(v, (int, float, np.integer, np.floating)) for v in vals):
        return ogr.OFTReal
    return ogr.OFTString


def _scalar(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (tuple, list)):
        return ",".join(str(x) for x in v)
    return v


def _create_layer(ds, name, geom_type, srs, rows, order=None, force_types=None):
    """A layer with fields inferred from the row dicts (first-seen order)."""
    from osgeo import ogr
    keys = list(order or [])
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    opts = ["FID=fid"] + (["SPATIAL_INDEX=YES"] if geom_type != ogr.wkbNone else [])
    lyr = ds.CreateLayer(name, srs, geom_type, options=opts)
    types = {}
    for k in keys:
        t = (force_types or {}).get(k) or _field_type([r.get(k) for r in rows])
        types[k] = t
        fd = ogr.FieldDefn(k, t)
        lyr.CreateField(fd)
    return lyr, keys, types


def _add_features(lyr, keys, types, rows, geoms):
    from osgeo import ogr
    defn = lyr.GetLayerDefn()
    for r, gwkb in zip(rows, geoms):
        f = ogr.Feature(defn)
        for k in keys:
            v = r.get(k)
            if v is None:
                continue
            t = types[k]
            if t == ogr.OFTDateTime:
                f.SetField(k, *v)
            else:
                f.SetField(k, int(v) if t == ogr.OFTInteger else float(v) if t == ogr.OFTReal else str(v))
        if gwkb is not None:
            f.SetGeometry(ogr.CreateGeometryFromWkb(gwkb))
        lyr.CreateFeature(f)


def _write_gpkg(path, world: World, styles: dict):
    from osgeo import ogr, osr
    tmp = _tmp(path)
    _discard(tmp)
    was = ogr.GetUseExceptions()
    ogr.UseExceptions()
    ds = None
    try:
        srs = osr.SpatialReference()
        srs.ImportFromEPSG(int(world.crs_epsg))
        srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(tmp)
        for name in POLYGON_LAYERS:
            feats = world.features.get(name, [])
            rows, geoms = [], []
            for geom, attrs in feats:
                row = {"id": attrs.get("id"), "class": name, "code": CLASS_CODES[name]}
                row.update({k: _scalar(v) for k, v in attrs.items() if k not in row})
                rows.append(row)
                mp = geom if geom.geom_type == "MultiPolygon" else MultiPolygon([geom])
                geoms.append(mp.wkb)
            lyr, keys, types = _create_layer(ds, name, ogr.wkbMultiPolygon, srs, rows,
                                             order=("id", "class", "code"))
            lyr.StartTransaction()
            _add_features(lyr, keys, types, rows, geoms)
            lyr.CommitTransaction()
        from shapely.geometry import Point
        lm_rows = [dict(id=lm.id, name=lm.name, kind=lm.kind, height=float(lm.height),
                        color="#%02x%02x%02x" % tuple(int(c) for c in lm.color[:3]))
                   for lm in world.landmarks]
        lm_geoms = [Point(lm.x, lm.y).wkb for lm in world.landmarks]
        tr_rows = [dict(id=i + 1, crown_radius=round(float(t.crown_radius), 3),
                        crown_bottom=round(float(t.crown_bottom), 3),
                        height=round(float(t.crown_top), 3)) for i, t in enumerate(world.trees)]
        tr_geoms = [Point(t.x, t.y).wkb for t in world.trees]
        for name, rows, geoms, order in (("landmarks", lm_rows, lm_geoms, ("id", "name", "kind", "height")),
                                         ("trees", tr_rows, tr_geoms, ("id", "crown_radius", "height"))):
            lyr, keys, types = _create_layer(ds, name, ogr.wkbPoint, srs, rows, order=order)
            lyr.StartTransaction()
            _add_features(lyr, keys, types, rows, geoms)
            lyr.CommitTransaction()
        # QGIS loads a layer's default style from this table when it opens the layer.
        st_rows = [dict(f_table_catalog="", f_table_schema="", f_table_name=n,
                        f_geometry_column="geom", styleName=n, styleQML=q, styleSLD="",
                        useAsDefault=1, description="Street2GIS simulated world", owner="",
                        ui="", update_time=(2000, 1, 1, 0, 0, 0, 0))   # fixed: reproducible files
                   for n, q in styles.items()]
        lyr, keys, types = _create_layer(ds, "layer_styles", ogr.wkbNone, None, st_rows,
                                         force_types={"update_time": ogr.OFTDateTime})
        lyr.StartTransaction()
        _add_features(lyr, keys, types, st_rows, [None] * len(st_rows))
        lyr.CommitTransaction()
        ds.FlushCache()
        ds = None
        return _commit(tmp, path)
    except BaseException:
        ds = None
        _discard(tmp)
        raise
    finally:
        if not was:
            ogr.DontUseExceptions()


# -------------------------------------------------------------------- entry
def write_world(world: World, folder: str, season: str = "summer") -> dict:
    """Write the world's GIS files into ``folder``; returns {name: path}.

    orthophoto.tif (RGB), classes.tif (+ classes.qml), heights.tif
    (+ heights.qml), reference.gpkg (+ reference_<layer>.qml)."""
    os.makedirs(folder, exist_ok=True)
    paths = {}
    ortho = orthophoto(world, season)
    paths["orthophoto"] = _write_raster(os.path.join(folder, "orthophoto.tif"),
                                        np.moveaxis(ortho, -1, 0), world,
                                        photometric="RGB", description=["red", "green", "blue"])
    cmap = {code: rgb + (255,) for code, rgb in CLASS_COLORS.items()}
    paths["classes"] = _write_raster(os.path.join(folder, "classes.tif"),
                                     world.ground_class.astype(np.uint8), world, nodata=NODATA,
                                     resampling=Resampling.mode, colormap=cmap,
                                     description="class code")
    paths["heights"] = _write_raster(os.path.join(folder, "heights.tif"),
                                     world.surface_height().astype(np.float32), world,
                                     nodata=HEIGHT_NODATA, description="surface height (m)")
    paths["classes_style"] = _write_text(os.path.join(folder, "classes.qml"), classes_qml())
    paths["heights_style"] = _write_text(os.path.join(folder, "heights.qml"), heights_qml())
    styles = layer_styles()
    paths["reference"] = _write_gpkg(os.path.join(folder, "reference.gpkg"), world, styles)
    for name, qml in styles.items():
        paths[f"{name}_style"] = _write_text(os.path.join(folder, f"reference_{name}.qml"), qml)
    return paths
