"""Calibration review: the LiDAR scan projected into the camera image through
the LiDAR-camera extrinsics, with sliders for rotation (about the camera's
x, y, z axes) and translation, the overlay redrawn live and the reprojection
RMS of the calibration's correspondences shown. Save stores the reviewed pose
as the session's ``lidar_to_camera`` calibration row. All computing goes
through algorithms/session_review.py (the core's overlay and
projection).
"""
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtWidgets import (QComboBox, QDialog, QDialogButtonBox, QGridLayout, QHBoxLayout, QLabel,
                                 QPushButton, QSlider, QVBoxLayout)

from ..algorithms import session_review as review
from .images import ImageView

# slider name, unit, steps each side, value of one step
ROTATION_SLIDERS = (("roll (x)", "°", 300, 0.01), ("pitch (y)", "°", 300, 0.01), ("yaw (z)", "°", 300, 0.01))
TRANSLATION_SLIDERS = (("x", "m", 200, 0.001), ("y", "m", 200, 0.001), ("z", "m", 200, 0.001))


class CalibrationReviewDialog(QDialog):
    """``gpkg``: the session saved into; ``extrinsics_json``: where to start
    from when the session has no ``lidar_to_camera`` row yet."""

    def __init__(self, gpkg, extrinsics_json=None, parent=None):
        super().__init__(parent)
        self.setWindowTitle(f"Street2GIS — calibration review: {gpkg}")
        self.gpkg = str(gpkg)
        self.base = review.session_extrinsics(self.gpkg)
        if self.base is None:
            if not extrinsics_json:
                raise ValueError("The session has no LiDAR-camera calibration yet: run 'Calibrate LiDAR to "
                                 "camera' and open its extrinsics JSON here.")
            self.base = review.extrinsics_from_json(extrinsics_json)
        self.current = self.base
        self.saved = False

        layout = QVBoxLayout(self)
        top = QHBoxLayout()
        top.addWidget(QLabel("Scene:"))
        self.scene_box = QComboBox()
        for pcd, image in self.base.scenes:
            self.scene_box.addItem(image.split("/")[-2] if "/" in image else image, (pcd, image))
        self.scene_box.currentIndexChanged.connect(self.redraw)
        top.addWidget(self.scene_box, 1)
        layout.addLayout(top)
        self.view = ImageView("LiDAR overlay", (480, 360))
        layout.addWidget(self.view, 1)
        self.rms_label = QLabel()
        layout.addWidget(self.rms_label)

        grid = QGridLayout()
        self.sliders, self.value_labels = [], []
        for row, (name, unit, steps, scale) in enumerate(ROTATION_SLIDERS + TRANSLATION_SLIDERS):
            slider = QSlider(Qt.Horizontal)
            slider.setRange(-steps, steps)
            slider.setValue(0)
            slider.valueChanged.connect(self.redraw)
            label = QLabel()
            grid.addWidget(QLabel(f"{'rotation' if unit == '°' else 'translation'} {name}"), row, 0)
            grid.addWidget(slider, row, 1)
            grid.addWidget(label, row, 2)
            self.sliders.append((slider, unit, scale))
            self.value_labels.append(label)
        layout.addLayout(grid)

        buttons = QDialogButtonBox(QDialogButtonBox.Close)
        self.save_button = QPushButton("Save into the session")
        reset = QPushButton("Reset")
        buttons.addButton(self.save_button, QDialogButtonBox.AcceptRole)
        buttons.addButton(reset, QDialogButtonBox.ResetRole)
        self.save_button.clicked.connect(self.save)
        reset.clicked.connect(self.reset)
        buttons.rejected.connect(self.reject)
        layout.addWidget(buttons)
        self.redraw()

    def deltas(self):
        values = [slider.value() * scale for slider, _, scale in self.sliders]
        return tuple(values[:3]), tuple(values[3:])

    def reset(self):
        for slider, _, _ in self.sliders:
            slider.setValue(0)

    def redraw(self, *_):
        rotation, translation = self.deltas()
        self.current = review.adjusted(self.base, rotation, translation)
        for label, (slider, unit, scale) in zip(self.value_labels, self.sliders):
            label.setText(f"{slider.value() * scale:+.3f} {unit}")
        scene = self.scene_box.currentData()
        if scene:
            self.view.show_rgb(review.overlay(self.current, scene[1], scene[0]))
        rms, base_rms = review.reprojection_rms(self.current), review.reprojection_rms(self.base)
        self.rms_label.setText("reprojection RMS: no correspondences stored" if rms is None else
                               f"reprojection RMS <b>{rms:.3f} px</b> (calibrated {base_rms:.3f} px) over "
                               f"{len(self.base.object_points)} correspondences")

    def save(self):
        review.save_extrinsics(self.gpkg, self.current)
        self.saved = True
        self.rms_label.setText(self.rms_label.text() + " · saved")
