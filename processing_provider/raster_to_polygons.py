"""street2gis:raster_to_polygons — the thesis's class raster -> polygon
conversion (contrast stretch, blur, threshold, morphology, tracing,
simplification, minimum area) as its own algorithm."""
from qgis.core import (QgsProcessing, QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterEnum, QgsProcessingParameterNumber,
                       QgsProcessingParameterRasterLayer, QgsProcessingParameterVectorDestination)

from ..algorithms.classes import CLASS_NAMES
from .base import Street2GisAlgorithm
from .styled_outputs import style_on_completion

CLASS_OPTIONS = tuple(CLASS_NAMES[code] for code in range(len(CLASS_NAMES)))  # index = code


class RasterToPolygonsAlgorithm(Street2GisAlgorithm):
    NAME = "raster_to_polygons"
    DISPLAY_NAME = "Class raster to polygons"
    GROUP = "Street2GIS"
    GROUP_ID = "street2gis"
    REQUIRES = (("cv2", "opencv-python-headless"), ("rasterio", "rasterio"))
    HELP = (
        "Turns a class raster (uint8 codes: 1 road, 2 sidewalk, 3 building, 4 vegetation, "
        "5 crosswalk, 0 other, 255 nodata) or a soft raster (one float band of scores per class) "
        "into one polygon layer with the fields <i>class</i> (text) and <i>code</i> (int), in the "
        "raster's CRS, the way the Street2GIS thesis does: contrast stretch (soft rasters only; a "
        "no-op on class codes), Gaussian blur (<b>SMOOTH_SIGMA</b> px), threshold to binary "
        "(largest smoothed class wins), closing then opening (<b>CLOSING</b>/<b>OPENING</b> px), "
        "small regions merged into their neighbours, tracing with GDAL polygonize, "
        "topology-preserving simplification (<b>SIMPLIFY</b> m; keep it under one pixel) and "
        "polygons under <b>MIN_AREA</b> m² dropped.<br>"
        "<b>CLASSES</b>: the classes to convert (default every class present except other). "
        "<b>OUTPUT</b>: GeoPackage, or ESRI Shapefile when the name ends in .shp; a QML style "
        "is written beside it (and stored in the GeoPackage). An empty result gives an empty "
        "layer and a warning. The raster must have a CRS; it is processed in strips under a "
        "memory budget. Each polygon carries <i>area_m2</i> and <i>confidence</i> (the mean vote share, %, "
        "of its cells, from the <i>_confidence.tif</i> street_to_gis writes beside its class raster; empty "
        "without one).<br><b>OUTPUT_SIDEWALK_NETWORK</b> (optional): the sidewalk and crosswalk "
        "centrelines of the class raster as lines with <i>f_type</i>, <i>width_m</i>, <i>length_m</i>, "
        "<i>from_node</i>, <i>to_node</i>, joined where they meet (docs/gis-outputs.md).")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterRasterLayer("INPUT", "Class raster"))
        self.addParameter(QgsProcessingParameterEnum(
            "CLASSES", "Classes (default: all present except other)", options=list(CLASS_OPTIONS),
            allowMultiple=True, optional=True))
        for name, label, default, kind in (
                ("SMOOTH_SIGMA", "Gaussian blur sigma (pixels)", 1.0, QgsProcessingParameterNumber.Double),
                ("CLOSING", "Closing radius (pixels)", 1, QgsProcessingParameterNumber.Integer),
                ("OPENING", "Opening radius (pixels)", 1, QgsProcessingParameterNumber.Integer),
                ("SIMPLIFY", "Simplification tolerance (m)", 0.2, QgsProcessingParameterNumber.Double),
                ("MIN_AREA", "Smallest polygon (m²)", 2.0, QgsProcessingParameterNumber.Double)):
            self.addParameter(QgsProcessingParameterNumber(name, label, kind, defaultValue=default,
                                                           minValue=0))
        self.addParameter(QgsProcessingParameterVectorDestination(
            "OUTPUT", "Polygons", QgsProcessing.TypeVectorPolygon))
        self.addParameter(QgsProcessingParameterVectorDestination(
            "OUTPUT_SIDEWALK_NETWORK", "Sidewalk network", QgsProcessing.TypeVectorLine, optional=True,
            createByDefault=False))
        self.addOutput(QgsProcessingOutputNumber("POLYGONS", "Number of polygons"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.gis.raster_to_polygons import raster_to_polygons
        layer = self.parameterAsRasterLayer(parameters, "INPUT", context)
        if layer is None:
            raise QgsProcessingException("INPUT is not a raster layer.")
        if layer.providerType() != "gdal":
            raise QgsProcessingException("INPUT must be a file raster (GeoTIFF or another GDAL format).")
        out = self.parameterAsOutputLayer(parameters, "OUTPUT", context).split("|")[0]
        if not out.lower().endswith((".gpkg", ".shp")):
            raise QgsProcessingException("OUTPUT must be a GeoPackage (.gpkg) or an ESRI Shapefile (.shp).")
        given = parameters.get("CLASSES") not in (None, "", [])   # unset must mean "all", not [0]
        codes = (self.parameterAsEnums(parameters, "CLASSES", context) or None) if given else None
        result = raster_to_polygons(
            class_raster_path=layer.source().split("|")[0], output_path=out, classes=codes,
            smooth_sigma_px=self.parameterAsDouble(parameters, "SMOOTH_SIGMA", context),
            min_area_m2=self.parameterAsDouble(parameters, "MIN_AREA", context),
            simplify_m=self.parameterAsDouble(parameters, "SIMPLIFY", context),
            closing_px=self.parameterAsInt(parameters, "CLOSING", context),
            opening_px=self.parameterAsInt(parameters, "OPENING", context),
            progress=progress)
        for w in result.warnings:
            feedback.pushWarning(w)
        for name, c in result.classes.items():
            feedback.pushInfo(f"{name}: {c.polygons} polygons, {c.area_m2:.1f} m²")
        style_on_completion(context, self.parameterAsOutputLayer(parameters, "OUTPUT", context))
        out_dict = {"OUTPUT": out, "POLYGONS": result.n_polygons}
        network = (self.parameterAsOutputLayer(parameters, "OUTPUT_SIDEWALK_NETWORK", context) or "").split("|")[0]
        if network:
            from ..algorithms.gis.sidewalk_network import sidewalk_network
            if not network.lower().endswith((".gpkg", ".shp")):
                raise QgsProcessingException("OUTPUT_SIDEWALK_NETWORK must be a GeoPackage (.gpkg) or an "
                                             "ESRI Shapefile (.shp).")
            net = sidewalk_network(layer.source().split("|")[0], network, progress=progress)
            for w in net.warnings:
                feedback.pushWarning(w)
            feedback.pushInfo(f"sidewalk network: {net.n_lines} lines, {net.length_m:.0f} m "
                              f"({net.crosswalk_length_m:.0f} m crosswalk), {net.parts} connected part(s)")
            style_on_completion(context, network)
            out_dict["OUTPUT_SIDEWALK_NETWORK"] = net.output
        return out_dict
