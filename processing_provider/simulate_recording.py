"""street2gis:simulate_recording — a seeded simulated city and a complete
DELTA-style recording of a ride through it, with ground truth."""
from dataclasses import asdict

from qgis.core import (QgsProcessingOutputFile, QgsProcessingOutputFolder, QgsProcessingOutputRasterLayer,
                       QgsProcessingOutputVectorLayer, QgsProcessingParameterBoolean,
                       QgsProcessingParameterEnum, QgsProcessingParameterExtent, QgsProcessingParameterFile,
                       QgsProcessingParameterFolderDestination, QgsProcessingParameterNumber)

from ..algorithms.simulation.layout_procedural import CITIES
from ..algorithms.simulation.traffic import TRAFFIC_LEVELS
from ..algorithms.simulation.trajectory import DIRECTIONS
from ..algorithms.simulation.world_model import SEASONS
from .base import Street2GisAlgorithm


class SimulateRecordingAlgorithm(Street2GisAlgorithm):
    NAME = "simulate_recording"
    DISPLAY_NAME = "Simulate recording"
    GROUP = "Simulation"
    GROUP_ID = "simulation"
    REQUIRES = (("cv2", "opencv-python-headless"), ("pyubx2", "pyubx2"),
                ("pynmeagps", "pynmeagps"), ("pypcd4", "pypcd4"))
    HELP = (
        "Generates a seeded synthetic city near Tartu (roads, sidewalks, crosswalks, "
        "buildings with heights, parks and street trees, 20–30 landmarks) and renders a "
        "complete recording of an e-scooter ride along its sidewalks, in the sensors' own "
        "formats: GNSS as UBX and NMEA, WitMotion IMU packets, a pinhole stereo pair, a "
        "wide-angle camera on its own clock, 64-beam LiDAR scans (PCD), two WAV tracks "
        "with a lag, and a LiDAR–camera calibration scene.<br><br>"
        "<b>OUTPUT</b> gets <i>world/</i> (orthophoto.tif, classes.tif, heights.tif, "
        "reference.gpkg, truth.json, per-frame true depth and labels) and <i>recording/</i> "
        "(see docs/recording-format.md).<br>"
        "<b>SEED</b> alone decides the city's layout; <b>CITY</b> grid = rectangular blocks, irregular = "
        "curved and diagonal streets, T-junctions, dead ends, sidewalks of varying width on both, one or no "
        "side, some behind a verge or a parking lane. <b>ROUTE_LENGTH</b> is the length of "
        "one sweep in metres. <b>DIRECTION</b> both = a clockwise then a counter-clockwise "
        "sweep of the same loop; clockwise and counterclockwise runs of one seed give a "
        "mapping run and a query run of the same world. <b>SEASON</b> changes vegetation, "
        "snow and sun. <b>TRAFFIC</b> parks cars along the curbs and sends cars, cyclists and "
        "pedestrians along the streets (class other in the truth labels). "
        "<b>ORTHOPHOTO_CHANGES</b> makes the orthophoto that many percent of objects out of "
        "date (the <i>changes</i> layer of reference.gpkg says what differs). <b>FURNITURE</b> "
        "adds lamps, poles, signs, bins, benches, bollards, fences and hedges; "
        "<b>CAMERA_EFFECTS</b> exposure and white-balance drift, motion blur, noise, JPEG and "
        "the wide camera's lens distortion (its coefficients in recording.json). <b>CAMERA_HEIGHT</b> and "
        "<b>STEREO_HFOV</b> change the rig (a backpack at 1.7 m, a narrower lens) for a domain the shipped "
        "models never saw.<br>"
        "<b>LAYOUT</b> builds the world from real data instead: an OpenStreetMap extract or a "
        "GeoPackage with layers roads (required), sidewalks, crosswalks, buildings, trees, green, "
        "in any CRS (docs/layouts.md); <b>EXTENT</b> the part of it to build; <b>ROUTE</b> a "
        "line to ride instead of a planned loop.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFolderDestination("OUTPUT", "Output folder"))
        self.addParameter(QgsProcessingParameterNumber(
            "SEED", "Seed (decides the city layout)", QgsProcessingParameterNumber.Integer,
            defaultValue=1, minValue=0))
        self.addParameter(QgsProcessingParameterNumber(
            "ROUTE_LENGTH", "Route length of one sweep (m)", QgsProcessingParameterNumber.Double,
            defaultValue=600.0, minValue=20.0, maxValue=20000.0))
        self.addParameter(QgsProcessingParameterEnum(
            "CITY", "Procedural city", options=list(CITIES), defaultValue=CITIES[0], usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterEnum(
            "SEASON", "Season", options=list(SEASONS), defaultValue=SEASONS[0],
            usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterEnum(
            "DIRECTION", "Direction", options=list(DIRECTIONS), defaultValue=DIRECTIONS[0],
            usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterEnum(
            "TRAFFIC", "Traffic and people", options=list(TRAFFIC_LEVELS), defaultValue="light",
            usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterNumber(
            "ORTHOPHOTO_CHANGES", "Objects changed since the orthophoto (%)",
            QgsProcessingParameterNumber.Double, defaultValue=0.0, minValue=0.0, maxValue=50.0))
        self.addParameter(QgsProcessingParameterBoolean("FURNITURE", "Street furniture", defaultValue=False))
        self.addParameter(QgsProcessingParameterBoolean("CAMERA_EFFECTS", "Camera effects", defaultValue=False))
        self.addParameter(QgsProcessingParameterNumber(
            "CAMERA_HEIGHT", "Camera height above the ground (m; 1.2 e-scooter, about 1.7 backpack)",
            QgsProcessingParameterNumber.Double, defaultValue=1.2, minValue=0.3, maxValue=5.0))
        self.addParameter(QgsProcessingParameterNumber(
            "STEREO_HFOV", "Stereo camera horizontal field of view (degrees)",
            QgsProcessingParameterNumber.Double, defaultValue=90.0, minValue=30.0, maxValue=150.0))
        self.addParameter(QgsProcessingParameterFile(
            "LAYOUT", "Real layout: OpenStreetMap .osm.pbf/.osm or municipal GeoPackage (empty: procedural city)",
            optional=True, fileFilter="Layouts (*.osm.pbf *.pbf *.osm *.gpkg)"))
        self.addParameter(QgsProcessingParameterExtent(
            "EXTENT", "Part of the layout to build (empty: all of it, or 600 x 600 m around its centre)",
            optional=True))
        self.addParameter(QgsProcessingParameterFile(
            "ROUTE", "Route line to ride (empty: a loop of ROUTE_LENGTH on the walkable network)",
            optional=True, fileFilter="Vector files (*.gpkg *.geojson *.shp *.kml *.gpx)"))
        self.addOutput(QgsProcessingOutputFolder("RECORDING", "Recording folder"))
        self.addOutput(QgsProcessingOutputFolder("WORLD", "World (truth) folder"))
        self.addOutput(QgsProcessingOutputFile("TRUTH", "Ground truth JSON"))
        # For graphical models: the world's orthophoto, class raster and reference layers.
        self.addOutput(QgsProcessingOutputRasterLayer("ORTHOPHOTO", "Orthophoto"))
        self.addOutput(QgsProcessingOutputRasterLayer("CLASSES", "Class raster (the truth at ride time)"))
        self.addOutput(QgsProcessingOutputVectorLayer("REFERENCE", "Reference layers (GeoPackage)"))

    def execute(self, parameters, context, progress, feedback):
        # Imported here so the algorithm registers (and says what to install)
        # even when an optional package is missing.
        from ..algorithms.simulation.recording import SimulationOptions, simulate_recording
        options = SimulationOptions(
            seed=self.parameterAsInt(parameters, "SEED", context),
            route_length_m=self.parameterAsDouble(parameters, "ROUTE_LENGTH", context),
            season=self.parameterAsEnumString(parameters, "SEASON", context),
            direction=self.parameterAsEnumString(parameters, "DIRECTION", context),
            traffic=self.parameterAsEnumString(parameters, "TRAFFIC", context),
            orthophoto_changes=self.parameterAsDouble(parameters, "ORTHOPHOTO_CHANGES", context),
            furniture=self.parameterAsBoolean(parameters, "FURNITURE", context),
            camera_effects=self.parameterAsBoolean(parameters, "CAMERA_EFFECTS", context),
            camera_height_m=self.parameterAsDouble(parameters, "CAMERA_HEIGHT", context),
            stereo_hfov_deg=self.parameterAsDouble(parameters, "STEREO_HFOV", context),
            layout=self.parameterAsFile(parameters, "LAYOUT", context) or "",
            extent=self._extent(parameters, context),
            route=self.parameterAsFile(parameters, "ROUTE", context) or "",
            irregular=self.parameterAsEnumString(parameters, "CITY", context) == "irregular")
        output = self.parameterAsString(parameters, "OUTPUT", context)
        result = simulate_recording(output, options=options, progress=progress)
        for name, path in asdict(result).items():
            feedback.pushInfo(f"{name}: {path}")
        return {"OUTPUT": output, "RECORDING": result.recording, "WORLD": result.world, "TRUTH": result.truth,
                "ORTHOPHOTO": result.orthophoto, "CLASSES": result.classes, "REFERENCE": result.reference}

    def _extent(self, parameters, context):
        """EXTENT as (xmin, ymin, xmax, ymax, crs WKT), or None when not set."""
        if not parameters.get("EXTENT"):
            return None
        rect = self.parameterAsExtent(parameters, "EXTENT", context)
        crs = self.parameterAsExtentCrs(parameters, "EXTENT", context)
        if rect.isNull() or rect.isEmpty():
            return None
        return (rect.xMinimum(), rect.yMinimum(), rect.xMaximum(), rect.yMaximum(),
                (crs.authid() or crs.toWkt()) if crs.isValid() else "EPSG:4326")
