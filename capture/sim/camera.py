"""A simulated UVC camera: a stand-in for ``cv2.VideoCapture`` that produces
frames from an image folder (sorted file names, looping) or a generated test
pattern, at ``fps`` on its own clock.

Like a V4L2 device it has a few buffers (4): a frame produced while all are
full replaces the oldest, which is counted in ``dropped`` — so a driver that
does not keep up loses frames visibly. ``raw`` frames are the encoded file
bytes as a 1-D uint8 array (what V4L2 gives for MJPEG with CONVERT_RGB off);
otherwise decoded BGR images.
"""
from __future__ import annotations

import collections
import threading
import time
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def image_files(folder) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_EXTS)


def test_pattern(k: int, width: int = 640, height: int = 240) -> np.ndarray:
    """A side-by-side pair (left | right) with the frame number, a moving bar."""
    img = np.zeros((height, width, 3), np.uint8)
    img[:] = (40, 90, 40)
    x = (k * 7) % width
    img[:, max(0, x - 8):x + 8] = (230, 230, 230)
    half = width // 2
    for eye, off in ((0, 0), (1, half)):
        cv2.putText(img, f"{k:06d} {'LR'[eye]}", (off + 10, height // 2), cv2.FONT_HERSHEY_SIMPLEX,
                    0.9, (0, 0, 255), 2)
    return img


class ImageFolderCamera:
    def __init__(self, folder=None, fps=15.0, raw=True, size=(640, 240), loop=True, buffers=4,
                 count=None):
        self.files = image_files(folder) if folder else []
        if folder and not self.files:
            raise FileNotFoundError(f"no images in {folder}")
        self._blobs = [p.read_bytes() for p in self.files]
        self.fps = float(fps)
        self.raw = raw
        self.size = size
        self.loop = loop
        self.count = count
        self.produced = 0
        self.dropped = 0
        self._queue = collections.deque()
        self._buffers = buffers
        self._cv = threading.Condition()
        self._current = None
        self._stop = threading.Event()
        self._open = True
        self._thread = threading.Thread(target=self._run, name="sim-camera", daemon=True)
        self._thread.start()

    def frame_source(self, k: int):
        """The encoded bytes (raw) or image of the k-th frame produced."""
        if self._blobs:
            if not self.loop and k >= len(self._blobs):
                return None
            blob = self._blobs[k % len(self._blobs)]
            return np.frombuffer(blob, np.uint8) if self.raw else cv2.imdecode(
                np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
        img = test_pattern(k, *self.size)
        if self.raw:
            return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].reshape(-1)
        return img

    def _run(self):
        t_next = time.monotonic()
        k = 0
        while not self._stop.is_set():
            dt = t_next - time.monotonic()
            if dt > 0 and self._stop.wait(dt):
                break
            if self.count is not None and k >= self.count:
                break
            frame = self.frame_source(k)
            if frame is None:
                break
            with self._cv:
                if len(self._queue) >= self._buffers:
                    self._queue.popleft()
                    self.dropped += 1
                self._queue.append(frame)
                self.produced += 1
                self._cv.notify()
            k += 1
            t_next += 1.0 / self.fps

    # ---------------------------------------------------- VideoCapture API
    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return self._open

    def grab(self, timeout=1.0):
        with self._cv:
            if not self._queue and timeout > 0:
                self._cv.wait(timeout)
            if not self._queue:
                return False
            self._current = self._queue.popleft()
            return True

    def retrieve(self):
        if self._current is None:
            return False, None
        frame, self._current = self._current, None
        return True, frame

    def read(self):
        return self.retrieve() if self.grab() else (False, None)

    def get(self, prop):
        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        return 0.0

    def set(self, prop, value):
        return False

    def stop_producing(self):
        self._stop.set()
        self._thread.join(1.0)

    def release(self):
        self._open = False
        self.stop_producing()

    def stats(self) -> dict:
        return {"produced": self.produced, "dropped": self.dropped,
                "queued": len(self._queue)}


class CameraEndpoint:
    """sim://NAME for a camera: the driver opens it with ``open_camera``."""

    def __init__(self, folder=None, fps=15.0, size=(640, 240), count=None):
        self.folder, self.fps, self.size, self.count = folder, fps, size, count
        self.cameras = []

    def open_camera(self, raw=True, buffers=4):
        cam = ImageFolderCamera(self.folder, fps=self.fps, raw=raw, size=self.size,
                                count=self.count, buffers=buffers)
        self.cameras.append(cam)
        return cam

    def start(self):
        return self

    def quiesce(self, timeout=1.0):
        for c in self.cameras:
            c.stop_producing()

    def stop(self):
        for c in self.cameras:
            c.release()
