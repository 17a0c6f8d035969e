"""Write the simulated world as GIS files: the orthophoto, the class and height
rasters (GeoTIFF, overviews, CRS + geotransform) and the reference vector
layers (one GeoPackage), each with a QGIS style beside it.

Every file is written under a temporary name in the same folder and renamed
into place when complete (``algorithms/atomic.py``), so a failure never leaves
a half-written file; the GeoPackage goes through the project's one GeoPackage
writer (``algorithms/geopackage.py``).
"""
from __future__ import annotations

import os
import traceback

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.enums import Resampling
from rasterio.transform import Affine
from shapely.geometry import MultiPolygon, Point

from ..atomic import atomic_path, atomic_write_text
from ..classes import CLASS_CODES, CLASS_COLORS, NODATA, REFERENCE_CLASSES
from ..geopackage import atomic_gpkg, gdal_exceptions, store_default_styles, write_features
from ..styles import classes_qml, heights_qml, layer_styles
from .orthophoto import orthophoto
from .world_model import World

HEIGHT_NODATA = -9999.0
POLYGON_LAYERS = REFERENCE_CLASSES  # the reference GeoPackage's polygon layers


def _overview_factors(shape, smallest=128):
    out, f = [], 2
    while min(shape) // f >= smallest:
        out.append(f)
        f *= 2
    return out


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
    # No .aux.xml side files: everything needed lives in the TIFF.
    with atomic_path(path) as tmp, rasterio.Env(GDAL_PAM_ENABLED="NO", COMPRESS_OVERVIEW="DEFLATE"):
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
    return path


# ------------------------------------------------------------ GeoPackage
def _scalar(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (tuple, list)):
        return ",".join(str(x) for x in v)
    return v


def _class_layer(name, features):
    """Rows and MultiPolygon WKBs of one class's (geometry, attributes) features."""
    rows, geoms = [], []
    for geom, attrs in features:
        row = {"id": attrs.get("id"), "class": name, "code": CLASS_CODES[name]}
        row.update({k: _scalar(v) for k, v in attrs.items() if k not in row})
        rows.append(row)
        mp = geom if geom.geom_type == "MultiPolygon" else MultiPolygon([geom])
        geoms.append(mp.wkb)
    return rows, geoms


def _point_layers(world: World):
    """(name, rows, point WKBs, field order) of the landmarks and the trees."""
    lm_rows = [dict(id=lm.id, name=lm.name, kind=lm.kind, height=float(lm.height),
                    color="#%02x%02x%02x" % tuple(int(c) for c in lm.color[:3]))
               for lm in world.landmarks]
    lm_geoms = [Point(lm.x, lm.y).wkb for lm in world.landmarks]
    tr_rows = [dict(id=i + 1, crown_radius=round(float(t.crown_radius), 3),
                    crown_bottom=round(float(t.crown_bottom), 3),
                    height=round(float(t.crown_top), 3)) for i, t in enumerate(world.trees)]
    tr_geoms = [Point(t.x, t.y).wkb for t in world.trees]
    return (("landmarks", lm_rows, lm_geoms, ("id", "name", "kind", "height")),
            ("trees", tr_rows, tr_geoms, ("id", "crown_radius", "height")))


def _change_layer(changes):
    """Rows and MultiPolygon WKBs of the orthophoto changes (changes.Change)."""
    rows = [{"id": i + 1, "kind": c.kind, "before": c.before, "after": c.after,
             "area_m2": round(float(c.geometry.area), 2)} for i, c in enumerate(changes)]
    geoms = [(c.geometry if c.geometry.geom_type == "MultiPolygon" else MultiPolygon([c.geometry])).wkb
             for c in changes]
    return rows, geoms


def _write_gpkg(path, world: World, styles: dict, changes=None):
    from osgeo import ogr, osr
    with gdal_exceptions(), atomic_gpkg(path) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        try:
            srs = osr.SpatialReference()
            srs.ImportFromEPSG(int(world.crs_epsg))
            srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
            for name in POLYGON_LAYERS:
                rows, geoms = _class_layer(name, world.features.get(name, []))
                write_features(ds, name, ogr.wkbMultiPolygon, srs, rows, geoms, order=("id", "class", "code"))
            for name, rows, geoms, order in _point_layers(world):
                write_features(ds, name, ogr.wkbPoint, srs, rows, geoms, order=order)
            if changes is not None:
                rows, geoms = _change_layer(changes)
                write_features(ds, "changes", ogr.wkbMultiPolygon, srs, rows, geoms,
                               order=("id", "kind", "before", "after", "area_m2"),
                               force_types={"id": ogr.OFTInteger, "kind": ogr.OFTString, "before": ogr.OFTString,
                                            "after": ogr.OFTString, "area_m2": ogr.OFTReal})
            store_default_styles(ds, styles, description="Street2GIS simulated world")
            ds.FlushCache()
        except BaseException as err:
            # frames of the traceback hold the dataset: free them so it closes
            # before the temporary file is removed
            traceback.clear_frames(err.__traceback__)
            raise
        finally:
            ds = None  # close before rename
    return path


# -------------------------------------------------------------------- entry
def write_world(world: World, folder: str, season: str = "summer", orthophoto_world: World | None = None,
                changes=None) -> dict:
    """Write the world's GIS files into ``folder``; returns {name: path}.

    orthophoto.tif (RGB), classes.tif (+ classes.qml), heights.tif
    (+ heights.qml), reference.gpkg (+ reference_<layer>.qml). The
    orthophoto shows ``orthophoto_world`` when given (its own epoch, with its
    traffic: realism.py); everything else shows ``world``. ``changes`` (a
    list, possibly empty) adds the reference layer ``changes``."""
    os.makedirs(folder, exist_ok=True)
    paths = {}
    ortho = orthophoto(orthophoto_world if orthophoto_world is not None else world, season)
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
    paths["classes_style"] = str(atomic_write_text(os.path.join(folder, "classes.qml"), classes_qml()))
    paths["heights_style"] = str(atomic_write_text(os.path.join(folder, "heights.qml"), heights_qml()))
    styles = layer_styles()
    paths["reference"] = _write_gpkg(os.path.join(folder, "reference.gpkg"), world, styles, changes)
    for name, qml in styles.items():
        paths[f"{name}_style"] = str(atomic_write_text(os.path.join(folder, f"reference_{name}.qml"), qml))
    return paths
