"""Images for display: files and RGB arrays as QPixmaps scaled to a label."""
import numpy as np
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtGui import QImage, QPixmap
from qgis.PyQt.QtWidgets import QLabel, QSizePolicy


def pixmap_from_rgb(rgb) -> QPixmap:
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w = rgb.shape[:2]
    image = QImage(rgb.data, w, h, 3 * w, QImage.Format_RGB888)
    return QPixmap.fromImage(image.copy())  # copy: the array may go away


class ImageView(QLabel):
    """A label that shows one image scaled to fit, with a caption when empty."""

    def __init__(self, caption, min_size=(200, 150), parent=None):
        super().__init__(parent)
        self.caption = caption
        self.setAlignment(Qt.AlignCenter)
        self.setMinimumSize(*min_size)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setStyleSheet("background: #202020; color: #d0d0d0;")
        self._pixmap = None
        self.setText(caption)

    def show_file(self, path):
        pixmap = QPixmap(str(path)) if path else QPixmap()
        self.show_pixmap(pixmap if not pixmap.isNull() else None, f"{self.caption}: no image")

    def show_rgb(self, rgb):
        self.show_pixmap(pixmap_from_rgb(rgb))

    def show_pixmap(self, pixmap, empty_text=None):
        self._pixmap = pixmap
        if pixmap is None:
            self.setPixmap(QPixmap())
            self.setText(empty_text or self.caption)
        else:
            self._rescale()

    def resizeEvent(self, event):  # noqa: N802 (Qt API)
        super().resizeEvent(event)
        self._rescale()

    def _rescale(self):
        if self._pixmap is not None:
            self.setPixmap(self._pixmap.scaled(self.size(), Qt.KeepAspectRatio, Qt.SmoothTransformation))
