"""Shared base of every Street2GIS Processing algorithm.

An algorithm module is glue: it declares parameters, turns QGIS feedback into
an ``algorithms.progress.Progress``, calls one core function and returns its
outputs. Expected failures (``UserError``) and cancellation become a
``QgsProcessingException`` with the core's message, so the user reads what is
wrong and what to do.

Import the core (and anything that needs optional packages) inside ``execute``,
not at module level: the algorithm then always registers, and a missing
package listed in ``REQUIRES`` gives a message naming what to install.
"""
import importlib
import os
import traceback

from qgis.core import QgsProcessingAlgorithm, QgsProcessingException, QgsProcessingParameterDefinition

from ..algorithms.atomic import cancel_on_signals
from ..algorithms.outputs import check_input_raster, check_output_path
from ..algorithms.progress import Cancelled, Progress, UserError

# destination parameter types -> whether the value is a folder
DESTINATIONS = {"rasterDestination": False, "vectorDestination": False, "fileDestination": False,
                "folderDestination": True}


class Street2GisAlgorithm(QgsProcessingAlgorithm):
    """Subclasses set NAME, DISPLAY_NAME, GROUP, GROUP_ID, HELP and implement
    ``initAlgorithm`` and ``execute(parameters, context, progress, feedback)`` (not ``run``: that is QgsProcessingAlgorithm.run, which processing.run() calls).
    ``REQUIRES`` lists (module, pip package) pairs checked before running;
    ``ADVANCED`` the parameters shown under the dialog's Advanced parameters."""

    NAME = ""
    DISPLAY_NAME = ""
    GROUP = ""
    GROUP_ID = ""
    HELP = ""
    REQUIRES = ()
    ADVANCED = ()

    def addParameter(self, parameter, createOutput=True):  # noqa: N802 (QGIS API)
        if parameter.name() in self.ADVANCED:
            parameter.setFlags(parameter.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        return super().addParameter(parameter, createOutput)

    def name(self):
        return self.NAME

    def displayName(self):  # noqa: N802 (QGIS API names)
        return self.DISPLAY_NAME

    def group(self):
        return self.GROUP

    def groupId(self):  # noqa: N802
        return self.GROUP_ID

    def shortHelpString(self):  # noqa: N802
        return self.HELP

    def createInstance(self):  # noqa: N802
        return type(self)()

    def missing_dependencies(self):
        """Names of pip packages this algorithm needs and cannot import."""
        missing = []
        for module, package in self.REQUIRES:
            try:
                importlib.import_module(module)
            except ImportError:
                missing.append(package)
        return missing

    @staticmethod
    def progress_for(feedback):
        """Adapt QgsProcessingFeedback to the core's Progress callback. The core
        repeats its stage text on every tick; the log gets it once per change."""
        last_message = [None]

        def on_progress(fraction, message):
            feedback.setProgress(100.0 * fraction)
            if message and message != last_message[0]:
                last_message[0] = message
                feedback.setProgressText(message)
        return Progress(on_progress, feedback.isCanceled, feedback.pushInfo)

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        missing = self.missing_dependencies()
        if missing:
            raise QgsProcessingException(
                f"{self.displayName()} needs the Python package(s) {', '.join(missing)}. "
                f"In desktop QGIS: menu Plugins > Street2GIS > Install Python packages…; in a checkout "
                f"of the plugin: `make setup`; or install them into the Python that runs QGIS.")
        try:
            self.check_destinations(parameters, context)
            # SIGTERM/SIGINT (qgis_process in a terminal, a batch killed) stop it like cancel
            with cancel_on_signals(self.progress_for(feedback)) as progress:
                return self.execute(parameters, context, progress, feedback)
        except UserError as err:
            raise QgsProcessingException(str(err)) from err
        except Cancelled as err:
            raise QgsProcessingException(f"{self.displayName()} was cancelled; nothing was written.") from err
        except QgsProcessingException:
            raise
        except Exception as err:  # unexpected: keep the trace in the log for a bug report
            feedback.reportError(traceback.format_exc())
            raise QgsProcessingException(f"{self.displayName()} failed: {err}") from err

    def checkParameterValues(self, parameters, context):  # noqa: N802
        """A raster file that exists but does not open (truncated, damaged) is
        named as such, and so is a layer a file lacks (``file.gpkg|layername=X``,
        with the names it has); QGIS alone reports either "not found"."""
        from ..algorithms.gis.metrics import LAYER_NAME_KEY, open_vector
        for definition in self.parameterDefinitions():
            value = parameters.get(definition.name())
            if not isinstance(value, str):
                continue
            try:
                if definition.type() == "raster" and os.path.isfile(value):
                    check_input_raster(value, parameter=definition.name())
                elif (definition.type() in ("vector", "source", "layer") and LAYER_NAME_KEY in value
                      and os.path.isfile(value.split("|")[0])):
                    open_vector(value, what=f"{definition.name()} file")
            except UserError as err:   # check_input_raster names the parameter itself
                text = str(err)
                return False, text if text.startswith(definition.name()) else f"{definition.name()}: {text}"
        return super().checkParameterValues(parameters, context)

    def check_destinations(self, parameters, context):
        """Every output location checked before any work (algorithms/outputs.py)."""
        for definition in self.destinationParameterDefinitions():
            is_folder = DESTINATIONS.get(definition.type())
            if is_folder is None or parameters.get(definition.name()) in (None, ""):
                continue
            value = (self.parameterAsString(parameters, definition.name(), context) if is_folder else
                     self.parameterAsFileOutput(parameters, definition.name(), context)
                     if definition.type() == "fileDestination" else
                     self.parameterAsOutputLayer(parameters, definition.name(), context).split("|")[0])
            if value and not value.startswith(("memory:", "ogr:", "postgres:")):
                check_output_path(value, parameter=definition.name(), folder=is_folder)

    def execute(self, parameters, context, progress, feedback):
        raise NotImplementedError
