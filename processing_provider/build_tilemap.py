"""street2gis:build_tilemap — the tile map of generated satellite views of a
mapping run (DESIGN.md contract 3)."""
from pathlib import Path

from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputNumber, QgsProcessingParameterBoolean,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterNumber, QgsProcessingParameterString)

from .base import Street2GisAlgorithm
from .styled_outputs import load_on_completion


class BuildTilemapAlgorithm(Street2GisAlgorithm):
    NAME = "build_tilemap"
    DISPLAY_NAME = "Build tile map (street2sat)"
    GROUP = "Localization"
    GROUP_ID = "localization"
    REQUIRES = (("onnxruntime", "onnxruntime"), ("cv2", "opencv-python-headless"))
    ADVANCED = ("GENERATOR", "LANDMARKS", "WORKERS", "SCHEDULER")
    HELP = (
        "Turns every geotagged street image of a mapping run into a generated satellite view (the "
        "street-to-satellite generator) and lists the landmarks it sees (the landmark segmentation "
        "model). The views become the tiles of a mosaic in capture order; the lookup layer "
        "<i>tiles</i> keeps each tile's number, position, time, heading and landmarks. Every image is "
        "also projected onto the ground with the shipped monocular depth model into the ground map "
        "(<i>ground_map.tif</i>) that the improved localization matches against.<br><br>"
        "<b>INPUT</b>: session GeoPackage of the mapping run (from Import recording; its "
        "<i>frames_stereo</i> images with interpolated positions and headings); several runs as "
        "'a.gpkg;b.gpkg' or 'folder/*.gpkg' make one tile map.<br>"
        "<b>WORKERS</b> > 1 makes the views on that many local Dask worker processes, <b>SCHEDULER</b> "
        "(tcp://host:8786) on an existing Dask cluster (docs/scaling.md).<br>"
        "<b>GENERATOR</b>, <b>LANDMARKS</b>: ONNX models with the Street2GIS contract (default: the "
        "shipped models, trained on simulated worlds).<br>"
        "<b>OUTPUT</b>: the tile map GeoPackage; the mosaics go to the folder "
        "<i>&lt;name&gt;_tiles</i> beside it.<br>"
        "<b>APPEND</b>: extend the existing tile map OUTPUT with this ride instead of replacing it (only the "
        "new ride's images go through the models; the map's ground map and shortlist index are updated). "
        "The ride must fit the map: the same models, projection settings, image stream and UTM zone, no "
        "frame already in the map. A failed append leaves the map as it was. Without an existing "
        "OUTPUT a new tile map is built.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile("INPUT", "Session GeoPackage(s) of the mapping run(s)",
                                                     extension="gpkg"))
        self.addParameter(QgsProcessingParameterFile("GENERATOR", "Generator model (ONNX; default: shipped)",
                                                     extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterFile("LANDMARKS", "Landmark model (ONNX; default: shipped)",
                                                     extension="onnx", optional=True))
        self.addParameter(QgsProcessingParameterFileDestination("OUTPUT", "Tile map",
                                                                fileFilter="GeoPackage (*.gpkg)"))
        self.addParameter(QgsProcessingParameterBoolean("APPEND", "Append the ride to the existing tile map OUTPUT",
                                                        defaultValue=False))
        self.addParameter(QgsProcessingParameterNumber("WORKERS", "Worker processes (1 = in this process)",
                                                       QgsProcessingParameterNumber.Integer, 1, minValue=1))
        self.addParameter(QgsProcessingParameterString("SCHEDULER", "Dask scheduler address (optional)",
                                                       optional=True))
        self.addOutput(QgsProcessingOutputNumber("TILES", "Tiles"))
        self.addOutput(QgsProcessingOutputFile("MOSAIC", "Mosaic"))

    def execute(self, parameters, context, progress, feedback):
        # imported here, after the base class has checked REQUIRES (onnxruntime, OpenCV)
        from ..algorithms.scaling.cluster import DaskSettings
        from ..algorithms.scaling.inputs import session_paths
        from ..algorithms.scaling.views import run_build_tilemap
        output = self.parameterAsFileOutput(parameters, "OUTPUT", context)
        settings = DaskSettings(workers=self.parameterAsInt(parameters, "WORKERS", context),
                                scheduler=self.parameterAsString(parameters, "SCHEDULER", context).strip() or None)
        sessions = session_paths(self.parameterAsFile(parameters, "INPUT", context))
        append = self.parameterAsBool(parameters, "APPEND", context)
        if append and not Path(output).exists():
            feedback.pushInfo(f"APPEND: {output} does not exist yet; building a new tile map")
        summary = run_build_tilemap(sessions=sessions if len(sessions) > 1 else sessions[0], output_gpkg=output,
                                    settings=settings,
                                    generator_path=self.parameterAsFile(parameters, "GENERATOR", context) or None,
                                    landmarks_path=self.parameterAsFile(parameters, "LANDMARKS", context) or None,
                                    append=append, progress=progress)
        if summary.appended_to:
            feedback.pushInfo(f"appended {summary.tiles - summary.appended_to} tiles to the "
                              f"{summary.appended_to} of {output}")
        feedback.pushInfo(f"{summary.tiles} tiles; skipped {summary.skipped_no_position} frames without "
                          f"a position and {summary.skipped_undecodable} images that do not decode")
        load_on_completion(context, f"{output}|layername=tiles", "tile map", "OUTPUT")
        return {"OUTPUT": output, "TILES": summary.tiles, "MOSAIC": summary.mosaic}
