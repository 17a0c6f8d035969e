"""Sync review: the thesis's frame-matching GUI. The stereo (reference) frame
and the camera frame it matches under the current clock offset, side by side.

Keys: Left/Right step through the stereo frames; Up/Down move the camera one
frame later/earlier against them (the offset changes by one camera frame
period); Shift+Up/Down by 10 ms. Save stores the offset in the session (the
camera frames re-timed, ``clock:camera`` replaced, ``sync`` rebuilt) through
algorithms/session_review.py.
"""
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtWidgets import QDialog, QDialogButtonBox, QGridLayout, QLabel, QPushButton, QVBoxLayout

from ..algorithms import session_review as review
from .images import ImageView

FINE_STEP_NS = 10_000_000


class SyncReviewDialog(QDialog):
    def __init__(self, gpkg, parent=None, reference="stereo"):
        super().__init__(parent)
        self.setWindowTitle(f"Street2GIS — sync review: {gpkg}")
        self.gpkg, self.reference = str(gpkg), reference
        self.streams = review.sync_streams_of(self.gpkg, reference)
        self.estimated = review.camera_clock(self.gpkg)
        self.offset_ns = self.estimated.offset_ns if self.estimated else int(
            self.streams.camera_device_ns[0] - self.streams.reference_ns[0])
        self.index = 0
        self.saved = False

        layout = QVBoxLayout(self)
        grid = QGridLayout()
        self.reference_view = ImageView(f"{reference} frame", (320, 240))
        self.camera_view = ImageView("camera frame", (320, 240))
        self.reference_label, self.camera_label = QLabel(), QLabel()
        grid.addWidget(self.reference_view, 0, 0)
        grid.addWidget(self.camera_view, 0, 1)
        grid.addWidget(self.reference_label, 1, 0)
        grid.addWidget(self.camera_label, 1, 1)
        layout.addLayout(grid)
        self.offset_label = QLabel()
        self.offset_label.setWordWrap(True)
        layout.addWidget(self.offset_label)
        layout.addWidget(QLabel("←/→ stereo frame · ↑/↓ camera one frame later/earlier · "
                                "Shift+↑/↓ ±10 ms · Save writes the offset into the session"))
        buttons = QDialogButtonBox(QDialogButtonBox.Close)
        self.save_button = QPushButton("Save offset")
        self.reset_button = QPushButton("Back to estimate")
        buttons.addButton(self.save_button, QDialogButtonBox.AcceptRole)
        buttons.addButton(self.reset_button, QDialogButtonBox.ResetRole)
        self.save_button.clicked.connect(self.save)
        self.reset_button.clicked.connect(self.reset)
        buttons.rejected.connect(self.reject)
        for button in (self.save_button, self.reset_button):
            button.setFocusPolicy(Qt.NoFocus)  # the arrow keys stay with the dialog
        layout.addWidget(buttons)
        self.setFocusPolicy(Qt.StrongFocus)
        self.refresh()

    def keyPressEvent(self, event):  # noqa: N802 (Qt API)
        key, shift = event.key(), bool(event.modifiers() & Qt.ShiftModifier)
        step = FINE_STEP_NS if shift else self.streams.camera_period_ns
        if key == Qt.Key_Right:
            self.index = min(self.index + 1, len(self.streams.reference_ns) - 1)
        elif key == Qt.Key_Left:
            self.index = max(self.index - 1, 0)
        elif key == Qt.Key_Up:
            self.offset_ns += step      # host = device - offset: a later camera frame matches
        elif key == Qt.Key_Down:
            self.offset_ns -= step
        else:
            super().keyPressEvent(event)
            return
        self.refresh()

    def reset(self):
        if self.estimated:
            self.offset_ns = self.estimated.offset_ns
        self.refresh()

    def refresh(self):
        camera_index, gap_ms = review.matched_camera_frame(self.streams, self.index, self.offset_ns)
        self.camera_index = camera_index
        self.reference_view.show_file(self.streams.reference_files[self.index])
        self.camera_view.show_file(self.streams.camera_files[camera_index])
        self.reference_label.setText(f"{self.reference} frame {self.index} / {len(self.streams.reference_ns) - 1}")
        self.camera_label.setText(f"camera frame {camera_index} (gap {gap_ms:+.1f} ms)")
        text = f"camera clock − host: <b>{self.offset_ns / 1e9:.3f} s</b>"
        if self.estimated:
            delta_ms = (self.offset_ns - self.estimated.offset_ns) / 1e6
            text += (f" · estimated {self.estimated.offset_ns / 1e9:.3f} s by {self.estimated.method} "
                     f"(confidence {self.estimated.confidence:.2f}) · adjusted by {delta_ms:+.0f} ms")
        self.offset_label.setText(text)

    def save(self):
        review.save_camera_offset(self.gpkg, self.offset_ns, reference=self.reference)
        self.estimated = review.camera_clock(self.gpkg)
        self.saved = True
        self.refresh()
