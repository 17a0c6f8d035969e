"""Write the simulated world as GIS files: the orthophoto, the class and height
rasters (GeoTIFF, overviews, CRS + geotransform) and the reference vector
layers (one GeoPackage), each with a QGIS style beside it.

Every file is written under a temporary name in the same folder and renamed
into place when complete, so a failure never leaves a half-written file.
"""
from __future__ import annotations

import os
from xml.sax.saxutils import escape

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.enums import Resampling
from rasterio.transform import Affine
from shapely.geometry import MultiPolygon

from .orthophoto import orthophoto
from .world_model import CLASS_CODES, CLASS_COLORS, CLASS_NAMES, NODATA, World

HEIGHT_NODATA = -9999.0
POLYGON_LAYERS = ("road", "sidewalk", "crosswalk", "building", "vegetation")
QGIS_STYLE_VERSION = "3.22.16-Białowieża"  # the QGIS that the styles were checked in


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


# --------------------------------------------------------------- styles
def _raster_qml(renderer_attrs, renderer_body, provider="", resampling_stage=""):
    """A QGIS raster style: the one renderer given, inside QGIS's standard pipe."""
    return f"""<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>
<qgis version="{QGIS_STYLE_VERSION}" styleCategories="AllStyleCategories">
  <pipe>
{provider}    <rasterrenderer {renderer_attrs} band="1" opacity="1" alphaBand="-1" nodataColor="">
      <rasterTransparency/>
      <minMaxOrigin>
        <limits>None</limits>
        <extent>WholeRaster</extent>
        <statAccuracy>Estimated</statAccuracy>
        <cumulativeCutLower>0.02</cumulativeCutLower>
        <cumulativeCutUpper>0.98</cumulativeCutUpper>
        <stdDevFactor>2</stdDevFactor>
      </minMaxOrigin>
{renderer_body}
    </rasterrenderer>
    <brightnesscontrast brightness="0" contrast="0" gamma="1"/>
    <huesaturation colorizeOn="0" colorizeRed="255" colorizeGreen="128" colorizeBlue="128" colorizeStrength="100" grayscaleMode="0" saturation="0"/>
    <rasterresampler maxOversampling="2"/>
{resampling_stage}  </pipe>
  <blendMode>0</blendMode>
</qgis>
"""


def classes_qml() -> str:
    """A paletted QGIS style for the class raster, named classes."""
    entries = "\n".join(
        f'        <paletteEntry value="{code}" color="#{r:02x}{g:02x}{b:02x}" label="{CLASS_NAMES[code]}" alpha="255"/>'
        for code, (r, g, b) in sorted(CLASS_COLORS.items()))
    body = f"""      <colorPalette>
{entries}
      </colorPalette>
      <colorramp type="randomcolors" name="[source]">
        <Option/>
      </colorramp>"""
    # Nearest-neighbour resampling: class codes must never be blended.
    provider = """    <provider>
      <resampling zoomedInResamplingMethod="nearestNeighbour" zoomedOutResamplingMethod="nearestNeighbour" enabled="false" maxOversampling="2"/>
    </provider>
"""
    return _raster_qml('type="paletted"', body, provider,
                       "    <resamplingStage>resamplingFilter</resamplingStage>\n")


def heights_qml(vmax: float = 30.0) -> str:
    """A pseudocolour QGIS style for the height raster (metres)."""
    stops = [(0.0, "#1a1a1a"), (0.3, "#3b4cc0"), (5.0, "#5fa8d3"), (12.0, "#9bd17a"),
             (20.0, "#f2c14e"), (vmax, "#d7301f")]
    items = "\n".join(f'            <item alpha="255" value="{v:g}" label="{v:g} m" color="{c}"/>'
                      for v, c in stops)
    body = f"""      <rastershader>
        <colorrampshader colorRampType="INTERPOLATED" classificationMode="1" clip="0" minimumValue="0" maximumValue="{vmax:g}">
{items}
        </colorrampshader>
      </rastershader>"""
    return _raster_qml(f'type="singlebandpseudocolor" classificationMin="0" classificationMax="{vmax:g}"', body)


def _options(props):
    opts = "\n".join(f'              <Option type="QString" name="{k}" value="{escape(v)}"/>'
                     for k, v in props.items())
    legacy = "\n".join(f'            <prop k="{k}" v="{escape(v)}"/>' for k, v in props.items())
    return f"""            <Option type="Map">
{opts}
            </Option>
{legacy}"""


def vector_qml(geometry: str, rgb, label_field: str | None = None) -> str:
    """A single-symbol QGIS style: 'polygon' (translucent fill) or 'point'."""
    r, g, b = rgb
    if geometry == "polygon":
        props = {"color": f"{r},{g},{b},150", "outline_color": f"{max(r - 60, 0)},{max(g - 60, 0)},{max(b - 60, 0)},255",
                 "outline_style": "solid", "outline_width": "0.26", "outline_width_unit": "MM",
                 "style": "solid", "joinstyle": "bevel"}
        sym_type, layer_class = "fill", "SimpleFill"
    else:
        props = {"color": f"{r},{g},{b},255", "name": "star" if label_field else "circle",
                 "outline_color": "35,35,35,255", "outline_style": "solid", "outline_width": "0.2",
                 "outline_width_unit": "MM", "size": "4" if label_field else "2", "size_unit": "MM",
                 "scale_method": "diameter", "angle": "0", "joinstyle": "bevel"}
        sym_type, layer_class = "marker", "SimpleMarker"
    labeling = ""
    if label_field:
        labeling = f"""
  <labeling type="simple">
    <settings calloutType="simple">
      <text-style fieldName="{label_field}" isExpression="0" fontSize="8" fontSizeUnit="Point" textColor="20,20,20,255" textOpacity="1" fontFamily="Sans Serif" namedStyle="Regular" fontWeight="50" fontItalic="0">
        <text-buffer bufferDraw="1" bufferSize="0.8" bufferSizeUnits="MM" bufferColor="255,255,255,255" bufferOpacity="1" bufferJoinStyle="128" bufferNoFill="1"/>
      </text-style>
      <placement placement="6" dist="1.5" distUnits="MM" priority="5" offsetType="0"/>
      <rendering drawLabels="1" obstacle="1" scaleVisibility="0" upsidedownLabels="0"/>
    </settings>
  </labeling>"""
    return f"""<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>
<qgis version="{QGIS_STYLE_VERSION}" styleCategories="Symbology|Labeling">
  <renderer-v2 type="singleSymbol" symbollevels="0" enableorderby="0" forceraster="0">
    <symbols>
      <symbol type="{sym_type}" name="0" alpha="1" clip_to_extent="1" force_rhr="0">
        <layer class="{layer_class}" enabled="1" pass="0" locked="0">
{_options(props)}
        </layer>
      </symbol>
    </symbols>
    <rotation/>
    <sizescale/>
  </renderer-v2>{labeling}
  <blendMode>0</blendMode>
  <featureBlendMode>0</featureBlendMode>
  <layerGeometryType>{0 if geometry == "point" else 2}</layerGeometryType>
</qgis>
"""


def layer_styles(world_feature_classes=POLYGON_LAYERS):
    """QML per reference layer name."""
    out = {name: vector_qml("polygon", CLASS_COLORS[CLASS_CODES[name]])
           for name in world_feature_classes}
    out["landmarks"] = vector_qml("point", (230, 40, 160), label_field="name")
    out["trees"] = vector_qml("point", (30, 110, 30))
    return out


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
