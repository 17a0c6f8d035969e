"""QGIS styles (QML) of every raster and layer the plugin writes: the class
raster's palette, the height and score rasters' colour ramps, the reference
and polygon layers' symbols. Colours and names come from ``classes``."""
from __future__ import annotations

import re
from xml.sax.saxutils import escape

from .classes import CLASS_CODES, CLASS_COLORS, REFERENCE_CLASSES, class_color, class_name, palette_entries

QGIS_STYLE_VERSION = "3.22.16-Białowieża"  # the QGIS that the styles were checked in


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
    entries = palette_entries()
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


def ramp_qml(stops, unit="", band=1) -> str:
    """A pseudocolour QGIS style interpolating ``stops`` [(value, "#rrggbb")] on ``band``."""
    items = "\n".join(f'            <item alpha="255" value="{v:g}" label="{v:g}{unit}" color="{c}"/>'
                      for v, c in stops)
    lo, hi = stops[0][0], stops[-1][0]
    body = f"""      <rastershader>
        <colorrampshader colorRampType="INTERPOLATED" classificationMode="1" clip="0" minimumValue="{lo:g}" maximumValue="{hi:g}">
{items}
        </colorrampshader>
      </rastershader>"""
    return _raster_qml(f'type="singlebandpseudocolor" classificationMin="{lo:g}" classificationMax="{hi:g}"',
                       body).replace('band="1"', f'band="{band}"', 1)


def heights_qml(vmax: float = 30.0) -> str:
    """The height raster (metres)."""
    return ramp_qml([(0.0, "#1a1a1a"), (0.3, "#3b4cc0"), (5.0, "#5fa8d3"), (12.0, "#9bd17a"),
                     (20.0, "#f2c14e"), (vmax, "#d7301f")], unit=" m")


def ssim_qml() -> str:
    """The SSIM map, 0..1 (viridis stops)."""
    return ramp_qml([(0.0, "#440154"), (0.25, "#3b528b"), (0.5, "#21918c"), (0.75, "#5ec962"), (1.0, "#fde725")])


def confidence_qml() -> str:
    """street_to_gis's confidence raster: band 1, the winning class's vote share (%)."""
    return ramp_qml([(0.0, "#b2182b"), (50.0, "#f4a582"), (75.0, "#d1e5f0"), (100.0, "#2166ac")], unit=" %")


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


def layer_styles(world_feature_classes=REFERENCE_CLASSES):
    """QML per reference layer name."""
    out = {name: vector_qml("polygon", CLASS_COLORS[CLASS_CODES[name]])
           for name in world_feature_classes}
    out["landmarks"] = vector_qml("point", (230, 40, 160), label_field="name")
    out["trees"] = vector_qml("point", (30, 110, 30))
    return out


def polygons_qml(codes=None) -> str:
    """A categorised QGIS style on ``code``, one symbol per class, built from
    the project's single-symbol polygon style (vector_qml)."""
    codes = sorted(CLASS_COLORS) if codes is None else sorted(codes)
    symbols, cats = [], []
    version = QGIS_STYLE_VERSION
    for i, code in enumerate(codes):
        qml = vector_qml("polygon", class_color(code))
        m = re.search(r"<symbol .*?</symbol>", qml, re.S)
        sym = m.group(0).replace('name="0"', f'name="{i}"', 1)
        symbols.append("      " + sym)
        label = class_name(code)
        cats.append(f'      <category render="true" symbol="{i}" value="{code}" label="{label}"/>')
    return _categorized_qml("code", cats, symbols, geometry_type=2, version=version)


def _categorized_qml(attr, cats, symbols, *, geometry_type, version=QGIS_STYLE_VERSION) -> str:
    """A categorised renderer on ``attr`` from ready category and symbol lines
    (QGIS's layerGeometryType: 1 line, 2 polygon)."""
    cats_s, syms_s = "\n".join(cats), "\n".join(symbols)
    return f"""<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>
<qgis version="{version}" styleCategories="Symbology|Labeling">
  <renderer-v2 type="categorizedSymbol" attr="{attr}" symbollevels="0" enableorderby="0" forceraster="0">
    <categories>
{cats_s}
    </categories>
    <symbols>
{syms_s}
    </symbols>
    <rotation/>
    <sizescale/>
  </renderer-v2>
  <blendMode>0</blendMode>
  <featureBlendMode>0</featureBlendMode>
  <layerGeometryType>{geometry_type}</layerGeometryType>
</qgis>
"""


def sidewalk_network_qml() -> str:
    """The sidewalk network's lines: categorised on ``f_type``, sidewalk and
    crosswalk in their class colours, 0.8 mm wide over a dark 1.4 mm casing
    (without it they vanish over the polygons of their own class)."""
    symbols, cats = [], []
    for i, (kind, code) in enumerate((("sidewalk", 2), ("crosswalk", 5))):
        r, g, b = class_color(code)
        layers = []
        for color, width in (("40,40,40,255", "1.4"), (f"{r},{g},{b},255", "0.8")):
            props = {"line_color": color, "line_style": "solid", "line_width": width,
                     "line_width_unit": "MM", "capstyle": "round", "joinstyle": "round"}
            layers.append(f"""        <layer class="SimpleLine" enabled="1" pass="0" locked="0">
{_options(props)}
        </layer>""")
        body = "\n".join(layers)
        symbols.append(f"""      <symbol type="line" name="{i}" alpha="1" clip_to_extent="1" force_rhr="0">
{body}
      </symbol>""")
        cats.append(f'      <category render="true" symbol="{i}" value="{kind}" label="{kind}"/>')
    return _categorized_qml("f_type", cats, symbols, geometry_type=1)
