"""The Street2GIS dock: open a session (its layers added, styled, temporal) and
a frame viewer tied to the map — click near a frame point (or select one):
its stereo pair, the camera frame at the same time and the LiDAR scan
projected through the session's calibration. Buttons open the sync and
calibration reviews. Display only: data come from
processing_provider/session_layers.py and algorithms/session_review.py.
"""
from pathlib import Path

from qgis.core import QgsFeatureRequest, QgsPointXY, QgsProject, QgsRectangle
from qgis.gui import QgsMapToolEmitPoint
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtWidgets import (QDockWidget, QFileDialog, QGridLayout, QHBoxLayout, QLabel, QMessageBox,
                                 QPushButton, QVBoxLayout, QWidget)

from ..algorithms.session import frames_layer
from ..algorithms import session_review
from ..processing_provider import session_layers
from .images import ImageView

REFERENCE = "stereo"
CLICK_TOLERANCE_PX = 8


class SessionPanel(QDockWidget):
    def __init__(self, iface, parent=None):
        super().__init__("Street2GIS", parent)
        self.setObjectName("Street2GisSessionPanel")
        self.iface = iface
        self.gpkg = None
        self.layers = []
        self.frames = None       # the reference frames layer
        self.frame = None
        self.dialogs = []
        self.map_tool = None

        body = QWidget()
        layout = QVBoxLayout(body)
        row = QHBoxLayout()
        self.open_button = QPushButton("Open session…")
        self.open_button.clicked.connect(self.choose_session)
        self.pick_button = QPushButton("Pick frame on map")
        self.pick_button.setCheckable(True)
        self.pick_button.toggled.connect(self.pick_on_map)
        row.addWidget(self.open_button)
        row.addWidget(self.pick_button)
        layout.addLayout(row)
        self.session_label = QLabel("No session open.")
        self.session_label.setWordWrap(True)
        layout.addWidget(self.session_label)
        grid = QGridLayout()
        self.left_view, self.right_view = ImageView("stereo left"), ImageView("stereo right")
        self.camera_view, self.lidar_view = ImageView("camera"), ImageView("LiDAR on stereo left")
        for i, view in enumerate((self.left_view, self.right_view, self.camera_view, self.lidar_view)):
            view.setMinimumSize(160, 120)
            grid.addWidget(view, i // 2, i % 2)
        layout.addLayout(grid, 1)
        self.frame_label = QLabel("Click a frame point on the map.")
        self.frame_label.setWordWrap(True)
        layout.addWidget(self.frame_label)
        row = QHBoxLayout()
        self.sync_button = QPushButton("Sync review…")
        self.calibration_button = QPushButton("Calibration review…")
        self.sync_button.clicked.connect(self.open_sync_review)
        self.calibration_button.clicked.connect(self.open_calibration_review)
        for button in (self.sync_button, self.calibration_button):
            button.setEnabled(False)
            row.addWidget(button)
        layout.addLayout(row)
        self.setWidget(body)

    # -------------------------------------------------------------- session
    def choose_session(self):
        path, _ = QFileDialog.getOpenFileName(self, "Open a Street2GIS session", "", "Session GeoPackage (*.gpkg)")
        if path:
            self.open_session(path)

    def open_session(self, gpkg):
        self.gpkg = str(gpkg)
        layers = session_layers.add_session_to_project(self.gpkg, QgsProject.instance())
        self.layers = layers
        self.frames = next((lyr for lyr in layers if lyr.name() == frames_layer(REFERENCE)), None)
        if self.frames is not None:
            self.frames.selectionChanged.connect(self._selection_changed)
        trajectory = next(lyr for lyr in layers if lyr.name() == "trajectory")
        canvas = self.iface.mapCanvas()
        extent = canvas.mapSettings().layerExtentToOutputExtent(trajectory, trajectory.extent())
        extent.scale(1.1)
        canvas.setExtent(extent)
        canvas.refresh()
        if self.frames is not None:
            self.iface.setActiveLayer(self.frames)
        self.session_label.setText(f"<b>{Path(self.gpkg).name}</b>: {', '.join(lyr.name() for lyr in layers)}")
        self.sync_button.setEnabled("camera" in [lyr.name()[len("frames_"):] for lyr in layers])
        self.calibration_button.setEnabled(True)
        return layers

    # ---------------------------------------------------------- frame viewer
    def pick_on_map(self, on):
        canvas = self.iface.mapCanvas()
        if on:
            self.map_tool = QgsMapToolEmitPoint(canvas)
            self.map_tool.canvasClicked.connect(self._clicked)
            canvas.setMapTool(self.map_tool)
        elif self.map_tool is not None:
            canvas.unsetMapTool(self.map_tool)
            self.map_tool = None

    def _clicked(self, point: QgsPointXY, _button=None):
        if self.frames is None:
            return
        canvas = self.iface.mapCanvas()
        radius = CLICK_TOLERANCE_PX * canvas.mapUnitsPerPixel()
        area = QgsRectangle(point.x() - radius, point.y() - radius, point.x() + radius, point.y() + radius)
        area = canvas.mapSettings().mapToLayerCoordinates(self.frames, area)
        hits = list(self.frames.getFeatures(QgsFeatureRequest().setFilterRect(area)))
        if hits:
            centre = canvas.mapSettings().mapToLayerCoordinates(self.frames, point)
            best = min(hits, key=lambda f: f.geometry().asPoint().sqrDist(centre))
            self.frames.selectByIds([best.id()])

    def _selection_changed(self, selected, *_):
        if selected:
            self.show_frame(self.frames.getFeature(selected[0])["frame"])

    def show_frame(self, frame):
        self.frame = int(frame)
        view = session_review.frame_view(self.gpkg, self.frame, REFERENCE)
        self.left_view.show_file(view.left)
        self.right_view.show_file(view.right)
        self.camera_view.show_file(view.camera)
        if view.lidar_overlay is not None:
            self.lidar_view.show_rgb(view.lidar_overlay)
        else:
            self.lidar_view.show_pixmap(None, "no LiDAR overlay")
        self.frame_label.setText(f"{view.caption}<br>LiDAR: {view.lidar_note}")
        return view

    # -------------------------------------------------------------- reviews
    def open_sync_review(self):
        from .sync_review import SyncReviewDialog
        return self._show(SyncReviewDialog(self.gpkg, self.iface.mainWindow()))

    def open_calibration_review(self, _checked=False, extrinsics_json=None):
        from .calibration_review import CalibrationReviewDialog
        if extrinsics_json is None and session_review.session_extrinsics(self.gpkg) is None:
            extrinsics_json, _ = QFileDialog.getOpenFileName(
                self, "Extrinsics JSON from 'Calibrate LiDAR to camera'", "", "JSON (*.json)")
            if not extrinsics_json:
                return None
        try:
            dialog = CalibrationReviewDialog(self.gpkg, extrinsics_json, self.iface.mainWindow())
        except (ValueError, OSError) as err:
            QMessageBox.warning(self, "Street2GIS", str(err))
            return None
        return self._show(dialog)

    def _show(self, dialog):
        dialog.setAttribute(Qt.WA_DeleteOnClose, False)
        dialog.finished.connect(self._session_changed)
        dialog.show()
        self.dialogs = [d for d in self.dialogs if d.isVisible()] + [dialog]
        return dialog

    def _session_changed(self, _result=None):
        """A review saved into the session (a new file renamed onto it): re-read it."""
        for layer in self.layers:
            if layer.providerType() == "ogr":
                layer.dataProvider().reloadData()
                layer.triggerRepaint()
        if self.frame is not None:
            self.show_frame(self.frame)

    def closeEvent(self, event):  # noqa: N802 (Qt API)
        self.pick_button.setChecked(False)
        super().closeEvent(event)
