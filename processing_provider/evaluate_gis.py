"""street2gis:evaluate_gis — a generated class map against a reference
(class raster or municipal vector layers, any CRS): alignment + SSIM and
per-class IoU / precision / recall / F1 / boundary F1, as JSON and HTML."""
from qgis.core import (QgsProcessing, QgsProcessingOutputFile, QgsProcessingOutputHtml,
                       QgsProcessingOutputNumber, QgsProcessingOutputRasterLayer, QgsProcessingParameterBoolean,
                       QgsProcessingParameterFolderDestination, QgsProcessingParameterMapLayer,
                       QgsProcessingParameterNumber, QgsProcessingParameterVectorLayer)

from .base import Street2GisAlgorithm
from .layer_inputs import parameter_as_layer_source
from .styled_outputs import load_on_completion


class EvaluateGisAlgorithm(Street2GisAlgorithm):
    NAME = "evaluate_gis"
    DISPLAY_NAME = "Evaluate GIS layers"
    GROUP = "Street2GIS"
    GROUP_ID = "street2gis"
    REQUIRES = (("cv2", "opencv-python-headless"), ("skimage", "scikit-image"),
                ("rasterio", "rasterio"))
    HELP = (
        "Compares a generated class map with a reference the way a municipality would.<br>"
        "<b>GENERATED</b>: a class raster (GeoTIFF, codes 1 road, 2 sidewalk, 3 building, "
        "4 vegetation, 5 crosswalk, nodata 255) or a polygon file with a <i>code</i> or "
        "<i>class</i> field. <b>REFERENCE</b>: a class raster, or vector layers (e.g. a "
        "GeoPackage with layers road, sidewalk, crosswalk, building, vegetation, or one layer "
        "with a code/class field) in any CRS: it is reprojected and rasterised onto the "
        "generated raster's grid.<br>"
        "Both can be picked from the project's layers (a loaded layer of a GeoPackage is scored as "
        "that one layer) or browsed to as a file (a GeoPackage file: all its layers).<br>"
        "<b>ALIGN</b>: the thesis's alignment — ORB keypoints, Hamming matching with Lowe's "
        "ratio, RANSAC homography with a grid search over N_ORB 500–2000, ratio 0.6–0.8 and "
        "threshold 1–5 px for the best SSIM, then ECC refinement; scores are reported both as "
        "georeferenced and after alignment. SSIM (Gaussian window, K1 0.01, K2 0.03) comes with "
        "an SSIM-map GeoTIFF. <b>TOLERANCE</b>: boundary-F1 tolerance in metres.<br>"
        "<b>SIDEWALK_NETWORK</b> (optional): a sidewalk network line layer (street_to_gis's "
        "OUTPUT_SIDEWALK_NETWORK), scored against the reference's sidewalk and crosswalk centrelines "
        "(their medial axis): length recall and precision within <b>TOLERANCE</b>, median width error.<br>"
        "<b>OUTPUT_FOLDER</b> receives report.json, report.html (tables and images), "
        "compare.png, errors.png, ssim.png and ssim_map.tif (+ style).")

    def initAlgorithm(self, config=None):  # noqa: N802
        # Map layers, so the dialog lists the loaded ones; a browsed file path stays the whole file
        # (parameter_as_layer_source's whole_file), as the shipped graphical model passes it.
        self.addParameter(QgsProcessingParameterMapLayer(
            "GENERATED", "Generated class raster or polygons",
            types=[QgsProcessing.TypeRaster, QgsProcessing.TypeVectorPolygon]))
        self.addParameter(QgsProcessingParameterMapLayer(
            "REFERENCE", "Reference raster or vector layers",
            types=[QgsProcessing.TypeRaster, QgsProcessing.TypeVectorAnyGeometry]))
        self.addParameter(QgsProcessingParameterNumber(
            "TOLERANCE", "Boundary F1 tolerance (m)", QgsProcessingParameterNumber.Double,
            defaultValue=1.0, minValue=0.0))
        self.addParameter(QgsProcessingParameterBoolean("ALIGN", "Align (ORB + RANSAC + ECC)",
                                                        defaultValue=True))
        self.addParameter(QgsProcessingParameterVectorLayer("SIDEWALK_NETWORK", "Sidewalk network lines (optional)",
                                                            [QgsProcessing.TypeVectorLine], optional=True))
        self.addParameter(QgsProcessingParameterFolderDestination("OUTPUT_FOLDER", "Report folder"))
        self.addOutput(QgsProcessingOutputHtml("OUTPUT_HTML", "Report"))
        self.addOutput(QgsProcessingOutputFile("OUTPUT_JSON", "Report (JSON)"))
        self.addOutput(QgsProcessingOutputRasterLayer("OUTPUT_SSIM", "SSIM map"))
        self.addOutput(QgsProcessingOutputNumber("MACRO_F1", "Macro F1"))
        self.addOutput(QgsProcessingOutputNumber("MACRO_IOU", "Macro IoU"))
        self.addOutput(QgsProcessingOutputNumber("SSIM", "SSIM"))
        self.addOutput(QgsProcessingOutputNumber("NETWORK_RECALL", "Sidewalk network length recall"))
        self.addOutput(QgsProcessingOutputNumber("NETWORK_PRECISION", "Sidewalk network length precision"))

    def execute(self, parameters, context, progress, feedback):
        from ..algorithms.gis.evaluate import evaluate_gis
        folder = self.parameterAsString(parameters, "OUTPUT_FOLDER", context)
        report = evaluate_gis(
            generated=parameter_as_layer_source(self, parameters, "GENERATED", context, whole_file=True).uri(),
            reference=parameter_as_layer_source(self, parameters, "REFERENCE", context, whole_file=True).uri(),
            output_folder=folder,
            tolerance_m=self.parameterAsDouble(parameters, "TOLERANCE", context),
            align=self.parameterAsBool(parameters, "ALIGN", context),
            network=_uri_or_none(parameter_as_layer_source(self, parameters, "SIDEWALK_NETWORK", context,
                                                            whole_file=True)),
            progress=progress)
        s = report.scores
        for name, c in s["classes"].items():
            if c["f1"] is not None:
                feedback.pushInfo(f"{name}: IoU {100 * c['iou']:.1f} %, F1 {100 * c['f1']:.1f} %")
        feedback.pushInfo(f"macro F1 {100 * (s['macro_f1'] or 0):.1f} %, SSIM {report.ssim:.3f}")
        n = report.network
        if n:
            feedback.pushInfo(f"sidewalk network: length recall {n['recall']}, precision {n['precision']} within "
                              f"{n['tolerance_m']} m; median width error {n['width_error_median_m']} m")
        load_on_completion(context, report.files.ssim_map, "SSIM map", "OUTPUT_SSIM", vector=False)
        return {"OUTPUT_FOLDER": folder, "OUTPUT_HTML": report.files.html,
                "OUTPUT_JSON": report.files.json, "OUTPUT_SSIM": report.files.ssim_map,
                "MACRO_F1": s["macro_f1"], "MACRO_IOU": s["macro_iou"], "SSIM": report.ssim,
                "NETWORK_RECALL": n["recall"] if n else None, "NETWORK_PRECISION": n["precision"] if n else None}


def _uri_or_none(source):
    return source.uri() if source is not None else None
