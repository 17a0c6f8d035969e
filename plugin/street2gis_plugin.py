"""Desktop side: registers the provider, a Street2GIS menu that opens each
algorithm's Processing dialog and the Street2GIS panel (sessions, frame
viewer, sync and calibration review), and offers to install missing Python
packages (never silently). Headless (qgis_process) ``iface`` is None and only the
provider is registered."""
from qgis.core import Qgis, QgsApplication

from ..processing_provider.provider import Street2GisProvider

MENU = "&Street2GIS"


class Street2GisPlugin:
    def __init__(self, iface):
        self.iface = iface
        self.provider = None
        self.actions = []
        self.panel = None

    def initProcessing(self):  # noqa: N802 (called by QGIS and qgis_process)
        if self.provider is None:
            self.provider = Street2GisProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):  # noqa: N802
        self.initProcessing()
        if self.iface is None:
            return
        from qgis.PyQt.QtWidgets import QAction
        panel_action = QAction(self.provider.icon(), "Street2GIS panel", self.iface.mainWindow())
        panel_action.triggered.connect(self.show_panel)
        self._add_menu_action(panel_action)
        for alg in sorted(self.provider.algorithms(), key=lambda a: a.displayName()):
            action = QAction(alg.icon(), alg.displayName(), self.iface.mainWindow())
            action.triggered.connect(lambda _=False, alg_id=alg.id(): self._open_dialog(alg_id))
            self._add_menu_action(action)
        deps_action = QAction("Install Python packages…", self.iface.mainWindow())
        deps_action.triggered.connect(self.show_dependency_dialog)
        self._add_menu_action(deps_action)
        self._offer_missing_packages()

    def _add_menu_action(self, action):
        self.iface.addPluginToMenu(MENU, action)
        self.actions.append(action)

    def _offer_missing_packages(self):
        """A message bar notice (not a modal dialog at start-up) with an Install… button."""
        from qgis.PyQt.QtWidgets import QPushButton
        from .dependency_dialog import missing_packages
        missing = missing_packages(self.provider)
        if not missing:
            return
        bar = self.iface.messageBar()
        item = bar.createMessage("Street2GIS", f"needs Python packages QGIS cannot import: {', '.join(missing)}.")
        button = QPushButton("Install…")
        button.clicked.connect(self.show_dependency_dialog)
        item.layout().addWidget(button)
        bar.pushWidget(item, Qgis.Warning)

    def show_panel(self, _checked=False):
        from qgis.PyQt.QtCore import Qt
        from .session_panel import SessionPanel
        if self.panel is None:
            self.panel = SessionPanel(self.iface, self.iface.mainWindow())
            self.iface.addDockWidget(Qt.RightDockWidgetArea, self.panel)
        self.panel.show()
        self.panel.raise_()
        return self.panel

    def show_dependency_dialog(self, _checked=False, python=None):
        from .dependency_dialog import DependencyDialog, missing_packages
        dialog = DependencyDialog(missing_packages(self.provider), self.iface.mainWindow(), python=python)
        dialog.show()
        self.dependency_dialog = dialog  # keep it alive while non-modal
        return dialog

    @staticmethod
    def _open_dialog(alg_id):
        import processing  # the Processing plugin ships with QGIS desktop
        processing.execAlgorithmDialog(alg_id)

    def unload(self):
        if self.iface is not None:
            for action in self.actions:
                self.iface.removePluginMenu(MENU, action)
        self.actions = []
        if self.panel is not None:
            self.panel.pick_on_map(False)
            self.iface.removeDockWidget(self.panel)
            self.panel.deleteLater()
            self.panel = None
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
