"""Desktop side: registers the provider and a Street2GIS menu that opens each
algorithm's Processing dialog. Headless (qgis_process) ``iface`` is None and
only the provider is registered."""
from qgis.core import QgsApplication

from ..processing_provider.provider import Street2GisProvider

MENU = "&Street2GIS"


class Street2GisPlugin:
    def __init__(self, iface):
        self.iface = iface
        self.provider = None
        self.actions = []

    def initProcessing(self):  # noqa: N802 (called by QGIS and qgis_process)
        if self.provider is None:
            self.provider = Street2GisProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):  # noqa: N802
        self.initProcessing()
        if self.iface is None:
            return
        from qgis.PyQt.QtWidgets import QAction
        for alg in sorted(self.provider.algorithms(), key=lambda a: a.displayName()):
            action = QAction(alg.icon(), alg.displayName(), self.iface.mainWindow())
            action.triggered.connect(lambda _=False, alg_id=alg.id(): self._open_dialog(alg_id))
            self.iface.addPluginToMenu(MENU, action)
            self.actions.append(action)

    @staticmethod
    def _open_dialog(alg_id):
        import processing  # the Processing plugin ships with QGIS desktop
        processing.execAlgorithmDialog(alg_id)

    def unload(self):
        if self.iface is not None:
            for action in self.actions:
                self.iface.removePluginMenu(MENU, action)
        self.actions = []
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
