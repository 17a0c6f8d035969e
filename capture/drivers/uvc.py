"""UVC cameras through OpenCV (V4L2), the ZED2i included: it appears as one
UVC device whose frames hold the left and right images side by side
(``split: "side_by_side"`` stores them as ``left/NNNNNN.png`` and
``right/NNNNNN.png`` with ``index.csv`` = ``frame,host_time_ns,left,right``,
the stereo layout of docs/recording-format.md).

A mono camera is stored as ``NNNNNN.jpg|png`` with ``frame,host_time_ns,file``.
``raw: true`` asks V4L2 for the camera's own MJPEG buffers and stores them as
delivered (no decode, no re-encode: the cheapest path on a Jetson).

``device`` may also be a folder of images (or ``sim://NAME``): a simulated
camera that produces its frames at ``fps`` on its own clock
(capture/sim/camera.py).
"""
from __future__ import annotations

import glob
import os
import queue
import threading
import time

import numpy as np

from .base import ConfigError, Driver
from ..storage import FrameStreamWriter

try:
    import cv2
except ImportError:  # pragma: no cover
    cv2 = None


def _ext_of(buf: np.ndarray) -> str | None:
    head = bytes(buf[:4])
    if head[:2] == b"\xff\xd8":
        return "jpg"
    if head == b"\x89PNG":
        return "png"
    return None


class UvcCameraDriver(Driver):
    TYPE = "uvc"
    UNIT = "frames"
    MODEL = "UVC camera"
    DEFAULTS = {"device": None,         # 0, /dev/video0, a folder of images, or sim://NAME
                "width": None, "height": None,   # requested frame size (both eyes for stereo)
                "fps": 15,
                "fourcc": "MJPG",
                "split": None,          # "side_by_side": a stereo pair in one frame (ZED2i)
                "image_format": "png",  # png (lossless) or jpg, when frames are encoded
                "jpeg_quality": 95,
                "raw": False,           # store the camera's MJPEG buffers as delivered
                "check_s": None,
                "stall_s": 1.0,         # no frame for this long: reopen the camera
                "buffers": 8,           # V4L2 buffers (CAP_PROP_BUFFERSIZE): frames held while busy
                "encoders": 2,          # threads encoding frames (PNG/JPEG)
                "queue_frames": 30,     # grabbed frames waiting for an encoder
                "model": None, "serial": None, "baseline_m": None}

    @classmethod
    def validate(cls, name, opts):
        if opts.get("device") is None:
            raise ConfigError(f"sensor {name}: \"device\" is required (0, /dev/video0, a folder "
                              f"of images, or sim://{name}).")
        if opts["split"] not in (None, "side_by_side"):
            raise ConfigError(f"sensor {name}: split must be null or \"side_by_side\".")
        if opts["image_format"] not in ("png", "jpg"):
            raise ConfigError(f"sensor {name}: image_format must be png or jpg.")
        if opts["raw"] and opts["split"]:
            raise ConfigError(f"sensor {name}: raw MJPEG buffers cannot be split into two eyes; "
                              f"set raw false (frames are then decoded and re-encoded).")
        if not 0 < float(opts["fps"]) <= 240:
            raise ConfigError(f"sensor {name}: fps must be in (0, 240], not {opts['fps']}.")

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self.cap = None
        self.frame_no = 0
        self._encoders = []
        self._enc_error = None
        self.info.update({"model": self.opt["model"] or self.MODEL, "serial": self.opt["serial"],
                          "fps": self.opt["fps"], "baseline_m": self.opt["baseline_m"]})

    def make_writer(self):
        if self.opt["split"]:
            return FrameStreamWriter(self.ctx.root, self.name, ("frame", "host_time_ns", "left", "right"),
                                     ("left", "right"))
        return FrameStreamWriter(self.ctx.root, self.name, ("frame", "host_time_ns", "file"))

    # ----------------------------------------------------------------- device
    def _open(self):
        if cv2 is None:
            raise ConfigError(f"{self.name}: cameras need the Python package opencv-python-headless.")
        dev = self.ctx.resolve(self.opt["device"])
        if not isinstance(dev, (str, int)):
            return dev.open_camera(raw=bool(self.opt["raw"] or self.opt["split"] is None),
                                   buffers=int(self.opt["buffers"]))
        if isinstance(dev, str) and os.path.isdir(dev):
            from ..sim.camera import ImageFolderCamera
            return ImageFolderCamera(dev, fps=float(self.opt["fps"]), raw=True,
                                     buffers=int(self.opt["buffers"]))
        target = int(dev) if isinstance(dev, int) or str(dev).isdigit() else str(dev)
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            have = ", ".join(sorted(glob.glob("/dev/video*"))) or "none"
            raise ConfigError(f"{self.name}: OpenCV cannot open camera {dev!r} (V4L2). Video "
                              f"devices on this host: {have}. Is it plugged in and not used by "
                              f"another program?")
        if self.opt["fourcc"]:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.opt["fourcc"]))
        if self.opt["width"]:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(self.opt["width"]))
        if self.opt["height"]:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(self.opt["height"]))
        cap.set(cv2.CAP_PROP_FPS, float(self.opt["fps"]))
        cap.set(cv2.CAP_PROP_BUFFERSIZE, int(self.opt["buffers"]))
        if self.opt["raw"]:
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        self.info.update({"width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                          "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                          "device_fps": cap.get(cv2.CAP_PROP_FPS)})
        return cap

    def _encode(self, img) -> bytes:
        ext = "." + self.opt["image_format"]
        params = [cv2.IMWRITE_JPEG_QUALITY, int(self.opt["jpeg_quality"])] if ext == ".jpg" else \
            [cv2.IMWRITE_PNG_COMPRESSION, 1]
        ok, buf = cv2.imencode(ext, img, params)
        if not ok:
            raise RuntimeError(f"OpenCV could not encode a {ext} image")
        return buf.tobytes()

    def _encode_frame(self, n, frame, t_ns):
        """(files, index row) of frame *n*, or None for a buffer that is no image."""
        raw = frame.ndim == 1 or (frame.ndim == 2 and frame.shape[0] == 1)
        if self.opt["split"]:
            img = cv2.imdecode(frame.reshape(-1), cv2.IMREAD_COLOR) if raw else frame
            if img is None:
                self.counters["garbage_bytes"] += int(frame.size)
                return None
            w = img.shape[1] // 2
            if self.info.get("width") is None:
                self.info.update({"width": w, "height": int(img.shape[0])})
            fmt = self.opt["image_format"]
            left, right = f"left/{n:06d}.{fmt}", f"right/{n:06d}.{fmt}"
            return {left: self._encode(img[:, :w]), right: self._encode(img[:, w:2 * w])}, \
                (n, t_ns, left, right)
        ext = _ext_of(frame.reshape(-1)) if raw else None
        if raw and ext is None:
            self.counters["garbage_bytes"] += int(frame.size)
            return None
        name = f"{n:06d}.{ext or self.opt['image_format']}"
        return {name: frame.reshape(-1).tobytes() if raw else self._encode(frame)}, (n, t_ns, name)

    def _write(self, files, row, t_ns):
        self.writer.write_frame(files, row, t_ns)
        self.counters["bytes"] += sum(len(v) for v in files.values())
        self.counters["chunks"] += 1
        self.counters["units"] += 1
        self.last_data_ns = t_ns
        if self.first_data_ns is None:
            self.first_data_ns = t_ns

    # Frames are grabbed (and stamped) by the driver thread and encoded by a
    # small pool (cv2.imencode releases the GIL), so a slow PNG/JPEG encode
    # never keeps the camera's buffers from being emptied; they are written
    # in grab order.
    def _start_encoders(self):
        self._jobs = queue.Queue(maxsize=max(1, int(self.opt["queue_frames"])))
        self._done = {}
        self._order = threading.Lock()
        self._next_write = self.frame_no
        self._enc_error = None
        self._encoders = [threading.Thread(target=self._encoder, name=f"capture-{self.name}-enc{i}",
                                           daemon=True) for i in range(max(1, int(self.opt["encoders"])))]
        for t in self._encoders:
            t.start()

    def _encoder(self):
        while True:
            job = self._jobs.get()
            if job is None:
                return
            n, frame, t_ns = job
            try:
                result = self._encode_frame(n, frame, t_ns) if self._enc_error is None else None
                with self._order:
                    self._done[n] = (result, t_ns)
                    while self._next_write in self._done:
                        res, t = self._done.pop(self._next_write)
                        self._next_write += 1
                        if res is not None and self._enc_error is None:
                            self._write(res[0], res[1], t)
            except Exception as err:        # DiskFull included: the grab loop raises it
                self._enc_error = err

    def _store(self, frame, t_ns):
        if self._enc_error is not None:
            raise self._enc_error
        self._jobs.put((self.frame_no, frame, t_ns))
        self.frame_no += 1

    def _stop_encoders(self):
        for _ in self._encoders:
            self._jobs.put(None)
        for t in self._encoders:
            t.join(30.0)
        self._encoders = []

    def _grab(self):
        """One frame: (host time, frame) or None when the camera gave nothing."""
        if not self.cap.grab():
            return None
        t = self.clock.now_ns()
        ok, frame = self.cap.retrieve()
        if not ok or frame is None:
            return None
        return t, frame

    # -------------------------------------------------------------- lifecycle
    def setup(self):
        self._start_encoders()
        self.cap = self._open()
        wait = self.check_s()
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and not self.stopping:
            got = self._grab()
            if got:
                self._store(got[1], got[0])
                return
            time.sleep(0.02)
        if not self.stopping:
            raise ConfigError(f"{self.name}: camera {self.opt['device']!r} opened but gave no "
                              f"frame in {wait:g} s (unsupported size/fps/format?).")

    def loop(self):
        stall = float(self.opt["stall_s"] or 1.0)
        misses_since = None
        while not self.stopping:
            got = self._grab()
            if got:
                self._store(got[1], got[0])
                misses_since = None
                continue
            now = time.monotonic()
            misses_since = misses_since or now
            if now - misses_since < stall:
                time.sleep(0.01)
                continue
            self._reopen()
            misses_since = None

    def _reopen(self):
        t_lost = self.clock.now_ns()
        self.state = "reconnecting"
        self.event("disconnected", reason="no frames")
        self.teardown()
        while not self.stopping:
            try:
                self.cap = self._open()
                break
            except ConfigError:
                time.sleep(float(self.ctx.recorder["reconnect_poll_s"]) or 0.05)
        t_back = self.clock.now_ns()
        self.counters["reconnects"] += 1
        self.state = "recording"
        self.event("reconnected", t0_ns=self.last_data_ns or t_lost, lost_ns=t_lost,
                   back_ns=t_back, gap_s=round((t_back - (self.last_data_ns or t_lost)) / 1e9, 3))

    def teardown(self):
        cap, self.cap = self.cap, None
        if cap is None:
            self._stop_encoders()
            return
        try:
            if hasattr(cap, "stop_producing"):
                # a simulated camera: store the frames still in its buffers
                cap.stop_producing()
                while cap.grab(timeout=0):
                    ok, frame = cap.retrieve()
                    if ok:
                        self._store(frame, self.clock.now_ns())
        finally:
            src = getattr(cap, "stats", None)
            if callable(src):
                self._source_stats = src()
            cap.release()
            self._stop_encoders()
            if self._enc_error is not None and self.error is None:
                self.error = f"{self.name}: {self._enc_error}"

    def extra_status(self):
        src = getattr(self.cap, "stats", None)
        if callable(src):
            return {"source": src()}
        return {"source": self._source_stats} if getattr(self, "_source_stats", None) else {}
