"""Time synchronisation: nearest-timestamp association, geotagging by
interpolation, audio lag by cross-correlation, the clock offset of a
camera without a shared clock (by its audio track, or by image similarity),
and the measurement times of the GNSS fixes (their arrival less the jitter
and the receiver's latency, estimated against the IMU:
``sensors/gnss_latency.py``).

All times are integer ns of the host clock unless a name says otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import session as S
from .io.audio import read_wav
from .io.base import monotonic_mask  # noqa: F401 (the readers' rule, used here too)
from .progress import SILENT, UserError
from .sensors.gnss_latency import gnss_timing

NS = 1_000_000_000
MAX_GAP_MS = 50.0


# ----------------------------------------------------------------- association
@dataclass
class Association:
    index: np.ndarray     # int64: matched index into the stream's times (-1: empty stream)
    gap_ns: np.ndarray    # int64: stream time - reference time of the match
    matched: np.ndarray   # bool: |gap| <= max gap

    @property
    def n_matched(self) -> int:
        return int(self.matched.sum())


def associate(reference_ns, times_ns, max_gap_ms: float = MAX_GAP_MS) -> Association:
    """Match every reference time to the nearest time of a stream.

    Sorted-array search (``np.searchsorted``): O((N + M) log M), vectorised; a
    KD-tree over 1-D times does the same work with more overhead (see
    bench/bench_sync.py). Ties go to the earlier sample. Times need not be
    sorted (they are argsorted first); the returned index is into the
    original order.
    """
    ref = np.asarray(reference_ns, dtype=np.int64)
    t = np.asarray(times_ns, dtype=np.int64)
    if t.size == 0:
        n = ref.size
        return Association(np.full(n, -1, np.int64), np.zeros(n, np.int64), np.zeros(n, bool))
    order = None
    if t.size > 1 and np.any(t[1:] < t[:-1]):
        order = np.argsort(t, kind="stable")
        t = t[order]
    i = np.searchsorted(t, ref, side="left")
    hi = np.minimum(i, t.size - 1)
    lo = np.maximum(i - 1, 0)
    d_hi = np.abs(t[hi] - ref)
    d_lo = np.abs(ref - t[lo])
    pick = np.where(d_lo <= d_hi, lo, hi)
    gap = t[pick] - ref
    matched = np.abs(gap) <= int(round(max_gap_ms * 1e6))
    if order is not None:
        pick = order[pick]
    return Association(pick.astype(np.int64), gap.astype(np.int64), matched)


def backwards_jumps(times_ns) -> np.ndarray:
    """Indices i where time[i] < time[i-1] (a clock step or a bad index)."""
    t = np.asarray(times_ns, dtype=np.int64)
    return np.flatnonzero(t[1:] < t[:-1]) + 1


# ------------------------------------------------------------------ geotagging
GEOTAG_OK = "interpolated"
GEOTAG_OUTSIDE = "outside track"
GEOTAG_GAP = "track gap"
GEOTAG_NONE = "no track"
# the flags of a geotag interpolated on the trajectory (sync re-geotags those frames when
# it re-times the fixes; "row position", "exif" and "clock not synced" stay)
GEOTAG_INTERPOLATED = (GEOTAG_OK, GEOTAG_OUTSIDE, GEOTAG_GAP, GEOTAG_NONE)


def geotag(track_ns, lat, lon, query_ns, max_gap_s: float = 5.0, heading=None):
    """Positions at ``query_ns`` by linear interpolation between the bracketing
    fixes (over ≤ 1 s between fixes the lat/lon line and the geodesic agree to
    millimetres). No extrapolation: a time before the first or after the last
    fix gets NaN and the flag ``outside track``; a time between fixes more
    than ``max_gap_s`` apart gets NaN and ``track gap``.

    Returns (lat, lon, flag[, heading]) arrays.
    """
    q = np.asarray(query_ns, dtype=np.int64)
    tt = np.asarray(track_ns, dtype=np.int64)
    n = q.size
    flag = np.full(n, GEOTAG_OK, dtype=object)
    out_lat = np.full(n, np.nan)
    out_lon = np.full(n, np.nan)
    out_head = np.full(n, np.nan)
    if tt.size == 0:
        flag[:] = GEOTAG_NONE
        return (out_lat, out_lon, flag, out_head) if heading is not None else (out_lat, out_lon, flag)
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    lat = np.asarray(lat, float)[order]
    lon = np.asarray(lon, float)[order]
    t0 = tt[0]
    ts = (tt - t0) / NS          # float seconds relative to the first fix: exact enough
    qs = (q - t0) / NS
    inside = (q >= tt[0]) & (q <= tt[-1])
    flag[~inside] = GEOTAG_OUTSIDE
    j = np.clip(np.searchsorted(ts, qs, side="right"), 1, len(ts) - 1) if len(ts) > 1 else np.zeros(n, int)
    if len(ts) > 1:
        span = ts[j] - ts[j - 1]
        gap = inside & (span > max_gap_s)
        flag[gap] = GEOTAG_GAP
        ok = inside & ~gap
        out_lat[ok] = np.interp(qs[ok], ts, lat)
        out_lon[ok] = np.interp(qs[ok], ts, lon)
        if heading is not None:
            h = np.radians(np.asarray(heading, float)[order])
            good = np.isfinite(h)
            if good.sum() >= 2:
                s = np.interp(qs[ok], ts[good], np.sin(h[good]))
                c = np.interp(qs[ok], ts[good], np.cos(h[good]))
                out_head[ok] = np.degrees(np.arctan2(s, c)) % 360.0
    else:  # a single fix: only its own instant is inside
        ok = inside
        out_lat[ok], out_lon[ok] = lat[0], lon[0]
    if heading is not None:
        return out_lat, out_lon, flag, out_head
    return out_lat, out_lon, flag


# ------------------------------------------------------------------ audio lag
@dataclass
class LagResult:
    lag_s: float          # time of the other track's sample 0 on the reference track's time line
    lag_samples: float    # the same in samples of ``rate``
    rate: int             # the higher of the two sample rates (the thesis resamples to it)
    confidence: float     # normalised correlation at the peak (0..1)
    sharpness: float      # coarse peak over the best peak outside ±0.5 s (>1: unambiguous)
    method: str = "audio cross-correlation"


def _envelope(x, block):
    n = len(x) // block
    e = np.sqrt(np.mean(np.square(x[: n * block].reshape(n, block), dtype=np.float64), axis=1))
    e = np.log1p(e / (np.median(e) + 1e-9))
    return e - e.mean()


def _divisor_at_most(n, limit):
    best = 1
    for d in range(1, int(math.isqrt(n)) + 1):
        if n % d == 0:
            for c in (d, n // d):
                if c <= limit:
                    best = max(best, c)
    return best


def audio_lag(reference, ref_rate: int, other, other_rate: int, max_lag_s: float | None = None,
              progress=SILENT) -> LagResult:
    """Lag of ``other`` against ``reference`` by cross-correlation.

    Two stages, the same estimator as one full-rate correlation but fast for
    long tracks: (1) the log-RMS envelopes at a common rate (a divisor of both
    sample rates, ≤ 1 kHz) are cross-correlated with FFTs over the whole
    tracks (scipy.signal.correlate); (2) around that coarse lag, a loud
    segment of the other track, resampled to the higher rate with a polyphase
    filter (scipy.signal.resample_poly), is cross-correlated with the
    reference at full rate; the argmax, refined by a parabola, is the lag.
    """
    from scipy import signal   # the import step uses this module without scipy

    x = np.asarray(reference, dtype=np.float32)
    y = np.asarray(other, dtype=np.float32)
    if x.size == 0 or y.size == 0:
        raise UserError("Audio lag needs two non-empty tracks.")
    env_rate = _divisor_at_most(math.gcd(int(ref_rate), int(other_rate)), 1000)
    ex, ey = _envelope(x, ref_rate // env_rate), _envelope(y, other_rate // env_rate)
    progress(0.2, "correlating audio envelopes")
    cc = signal.correlate(ex, ey, mode="full", method="fft")
    lags = np.arange(-len(ey) + 1, len(ex))
    if max_lag_s is not None:
        keep = np.abs(lags) <= max_lag_s * env_rate
        cc, lags = cc[keep], lags[keep]
    k = int(np.argmax(cc))
    coarse_s = lags[k] / env_rate
    far = np.abs(lags - lags[k]) > 0.5 * env_rate
    sharp = float(cc[k] / max(np.max(cc[far]), 1e-12)) if far.any() else float("inf")

    # --- fine stage at the higher rate -----------------------------------------
    progress(0.6, "refining the lag at full rate")
    rate = max(int(ref_rate), int(other_rate))
    g = math.gcd(rate, int(other_rate))
    up_y, down_y = rate // g, int(other_rate) // g
    g2 = math.gcd(rate, int(ref_rate))
    up_x, down_x = rate // g2, int(ref_rate) // g2
    seg_s, margin_s = 4.0, 3.0 / env_rate + 0.005
    # the loudest seg_s of the other track that overlaps the reference at the coarse lag
    win = max(int(seg_s * env_rate), 1)
    ey_energy = np.convolve(np.exp(ey), np.ones(win), mode="valid") if len(ey) > win else np.array([0.0])
    starts = np.arange(len(ey_energy)) / env_rate          # s on the other track
    in_ref = (starts + coarse_s - margin_s >= 0) & (starts + seg_s + coarse_s + margin_s <= len(x) / ref_rate)
    if not in_ref.any():
        raise UserError("The two audio tracks overlap too little to align them.")
    s0 = float(starts[np.flatnonzero(in_ref)[np.argmax(ey_energy[in_ref])]])
    seg_other = y[int(s0 * other_rate): int((s0 + seg_s) * other_rate)]
    a0 = s0 + coarse_s - margin_s
    seg_ref = x[int(a0 * ref_rate): int((a0 + seg_s + 2 * margin_s) * ref_rate) + 1]
    yo = signal.resample_poly(seg_other, up_y, down_y) if up_y != down_y else seg_other
    xr = signal.resample_poly(seg_ref, up_x, down_x) if up_x != down_x else seg_ref
    a0 = int(a0 * ref_rate) / ref_rate          # exact start of the reference segment
    s0 = int(s0 * other_rate) / other_rate
    c = signal.correlate(xr, yo, mode="valid", method="fft")   # c[j]: yo aligned at xr[j]
    if c.size == 0:
        raise UserError("The audio tracks are too short to align at full rate.")
    j = int(np.argmax(c))
    frac = 0.0
    if 0 < j < len(c) - 1:
        den = c[j - 1] - 2 * c[j] + c[j + 1]
        if den < 0:
            frac = 0.5 * (c[j - 1] - c[j + 1]) / den
    seg_at = a0 + (j + frac) / rate             # where the other segment starts on the reference
    lag_s = seg_at - s0
    xa = xr[j: j + len(yo)]
    conf = float(np.dot(xa, yo) / (np.linalg.norm(xa) * np.linalg.norm(yo) + 1e-12))
    progress(1.0, "audio lag done")
    return LagResult(lag_s=float(lag_s), lag_samples=float(lag_s * rate), rate=rate,
                     confidence=conf, sharpness=sharp)


# ------------------------------------------------------ camera clock by images
@dataclass
class ImageOffsetResult:
    offset_ns: int        # device time − host time
    confidence: float     # mean NCC at the best offset
    sharpness: float      # best score over the best score > 2 frame periods away
    method: str = "image similarity"


def image_descriptor(img, crop: float = 1.0, size: int = 24):
    """Grey, centre-cropped (``crop`` of the width/height), resized, zero-mean,
    unit-norm: a tiny appearance signature for normalised cross-correlation."""
    import cv2   # only the image method needs OpenCV here

    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    h, w = g.shape
    ch, cw = int(round(h * crop)), int(round(w * crop))
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    g = cv2.resize(g[y0: y0 + ch, x0: x0 + cw], (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    g = cv2.GaussianBlur(g, (3, 3), 0).ravel()
    g -= g.mean()
    return g / (np.linalg.norm(g) + 1e-9)


def image_clock_offset(ref_ns, ref_desc, dev_ns, dev_desc, prior_offset_ns: int,
                       window_s: float = 30.0, step_s: float | None = None,
                       progress=SILENT) -> ImageOffsetResult:
    """Offset (device − host) of a camera without a shared clock, by image
    similarity against the reference camera over ``prior ± window_s``.

    For a candidate offset every camera frame is compared (NCC of
    descriptors) with the reference appearance at its host time, linearly
    interpolated between the two bracketing reference frames; the score is
    the mean NCC. A coarse grid (a quarter of the reference frame period) is
    refined by a finer one around the best offset. This replaces the thesis's
    manual matching GUI.
    """
    ref_ns = np.asarray(ref_ns, np.int64)
    dev_ns = np.asarray(dev_ns, np.int64)
    R = np.asarray(ref_desc, np.float32)
    D = np.asarray(dev_desc, np.float32)
    if len(ref_ns) < 3 or len(dev_ns) < 3:
        raise UserError("Image similarity needs at least 3 frames in each stream.")
    period = float(np.median(np.diff(np.sort(ref_ns)))) / NS
    step_s = step_s or period / 4
    t_ref = (ref_ns - ref_ns[0]) / NS

    def score(offset_s):
        host = (dev_ns - prior_offset_ns - ref_ns[0]) / NS - offset_s
        ok = (host >= t_ref[0]) & (host <= t_ref[-1])
        if ok.sum() < 3:
            return -1.0
        h = host[ok]
        j = np.clip(np.searchsorted(t_ref, h, side="right"), 1, len(t_ref) - 1)
        w = ((h - t_ref[j - 1]) / np.maximum(t_ref[j] - t_ref[j - 1], 1e-9))[:, None]
        interp = (1 - w) * R[j - 1] + w * R[j]
        interp /= np.linalg.norm(interp, axis=1, keepdims=True) + 1e-9
        return float(np.mean(np.sum(interp * D[ok], axis=1)))

    grid = np.arange(-window_s, window_s + 1e-9, step_s)
    scores = np.array([score(o) for o in grid])
    progress(0.7, "refining the image offset")
    k = int(np.argmax(scores))
    fine = np.arange(grid[k] - step_s, grid[k] + step_s + 1e-9, step_s / 20)
    fs = np.array([score(o) for o in fine])
    best = float(fine[int(np.argmax(fs))])
    far = np.abs(grid - best) > 2 * period
    sharp = float(fs.max() / max(scores[far].max(), 1e-6)) if far.any() else float("inf")
    return ImageOffsetResult(offset_ns=int(prior_offset_ns + round(best * NS)),
                             confidence=float(fs.max()), sharpness=sharp)


# ------------------------------------------------------------ the whole step
CAMERA_METHODS = ("auto", "audio", "image", "none")


@dataclass
class StreamMatch:
    matched: int           # reference frames with a match within the largest gap
    total: int             # reference frames


@dataclass
class ClockOffset:
    """One estimated offset or lag, as stored in the session's calibration layer."""
    name: str              # "clock:camera", "audio_lag:camera", "gnss_latency"
    kind: str              # "clock_offset", "audio_lag" or "gnss_latency"
    stream: str
    reference: str
    offset_ns: int
    confidence: float
    method: str
    value: dict            # the method's own figures (value_json)
    created_utc: str

    def as_row(self) -> dict:
        return {"name": self.name, "kind": self.kind, "stream": self.stream,
                "reference": self.reference, "offset_ns": self.offset_ns,
                "confidence": self.confidence, "method": self.method, "value_json": self.value,
                "created_utc": self.created_utc}


@dataclass
class SyncResult:
    reference: str
    matched: dict          # stream -> StreamMatch
    offsets: list          # ClockOffset of each estimate written to the calibration layer
    log: list


@dataclass
class CameraClock:
    """The camera clock estimate: device − host, by audio or by images."""
    offset_ns: int
    confidence: float
    method: str
    value: dict            # the method's own figures
    lag: LagResult | None = None   # the audio lag it came from (audio only)


def _camera_offset_by_audio(recording, manifest, info, progress) -> CameraClock | None:
    cam = manifest.get("sensors", {}).get("camera", {})
    aud = info.get("audio")
    cam_wav = Path(recording) / "camera" / "audio.wav"
    if not aud or "audio_start_device_time_ns" not in cam or not cam_wav.is_file():
        return None
    rec = read_wav(Path(recording) / aud["recorder"])
    camw = read_wav(cam_wav)
    lag = audio_lag(rec.samples, rec.rate, camw.samples, camw.rate, progress=progress)
    # recorder sample 0 at host time H0; camera-audio sample 0 at device time D0 and,
    # by the lag, at host time H0 + lag (+ the recorder's own index sample offset)
    h0 = int(aud["host_time_ns"]) - int(round(int(aud.get("sample", 0)) / rec.rate * NS))
    cam_audio_host_ns = h0 + int(round(lag.lag_s * NS))
    offset_ns = int(cam["audio_start_device_time_ns"]) - cam_audio_host_ns
    return CameraClock(offset_ns=offset_ns, confidence=lag.confidence, method=lag.method,
                       value={"lag_s": lag.lag_s, "lag_samples": lag.lag_samples, "rate": lag.rate,
                              "sharpness": lag.sharpness}, lag=lag)


def _descriptors(folder, files, crop, progress):
    import cv2
    out = []
    for i, f in enumerate(files):
        img = cv2.imread(str(folder / str(f)), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise UserError(f"{folder / str(f)} does not decode.")
        out.append(image_descriptor(img, crop=crop))
        if i % 20 == 0:
            progress(i / len(files), "image descriptors")
    return np.array(out)


def _camera_offset_by_images(recording, manifest, frames_ref, frames_cam, window_s,
                             progress) -> CameraClock:
    sens = manifest.get("sensors", {})
    ref_k, cam_k = sens.get("stereo", {}).get("intrinsics"), sens.get("camera", {}).get("intrinsics")
    crop = 1.0
    if ref_k and cam_k:  # the camera's centre crop that covers the reference camera's view
        crop = float(np.clip((ref_k["width"] / (2 * ref_k["fx"])) / (cam_k["width"] / (2 * cam_k["fx"])), 0.2, 1.0))
    rec = Path(recording)
    rd = _descriptors(rec / "stereo", frames_ref["file"], 1.0, progress.sub(0, 0.4))
    cd = _descriptors(rec / "camera", frames_cam["file"], crop, progress.sub(0.4, 0.8))
    prior = int(frames_cam["device_time_ns"][0]) - int(frames_ref["host_time_ns"][0])
    r = image_clock_offset(frames_ref["host_time_ns"], rd, frames_cam["device_time_ns"], cd, prior,
                           window_s=window_s, progress=progress.sub(0.8, 1.0))
    return CameraClock(offset_ns=r.offset_ns, confidence=r.confidence, method=r.method,
                       value={"sharpness": r.sharpness, "window_s": window_s})


GNSS_LATENCY = "gnss_latency"


def _retime_gnss(session_path, traj, manifest, latency_s, now, log) -> ClockOffset | None:
    """Put the trajectory's fixes at their measurement times on the host clock
    (``gnss_latency.gnss_timing``), in place: ``host_time_ns`` becomes the
    measurement time, ``arrival_ns`` keeps the arrival stamp (and is what a
    second run starts from, so nothing is subtracted twice). Returns the
    calibration row, None when there is nothing to re-time."""
    if len(traj.get("host_time_ns", [])) == 0 or "utc_ns" not in traj:
        log.append("GNSS timing: the trajectory has no fixes with their own UTC time; not re-timed")
        return None
    arrival = np.asarray(traj.get("arrival_ns", traj["host_time_ns"]), np.int64)
    utc = np.asarray(traj["utc_ns"], np.int64)
    try:
        imu = S.read_layer(session_path, S.IMU)
    except UserError:
        imu = None
    baud = (manifest.get("sensors", {}).get("imu") or {}).get("baud")
    g = gnss_timing(arrival, utc, traj.get("speed"), traj.get("heading"), imu=imu, imu_baud=baud,
                    latency_s=latency_s)
    if g is None:
        log.append("GNSS timing: the fixes are timed by the receiver's own UTC (no host index); "
                   "nothing to re-time")
        return None
    known = (arrival > 0) & (utc > 0)
    traj["arrival_ns"] = arrival
    traj["host_time_ns"] = np.where(known, g.measured_ns, arrival).astype(np.int64)
    v = g.value
    shift = (arrival[known] - traj["host_time_ns"][known]) / 1e6
    if g.lag is not None and not g.fallback:
        log.append(f"GNSS latency {g.latency_ns / 1e6:.1f} ms ± {g.lag.sigma_s * 1e3:.1f} ms against the IMU "
                   f"(correlation {g.lag.correlation:.3f}; {g.imu_note})")
    elif latency_s is not None:
        log.append(f"GNSS latency {g.latency_ns / 1e6:.1f} ms as given")
    else:
        log.append(f"GNSS latency NOT estimated: {g.fallback}. The fixes are timed at their earliest "
                   "arrival (jitter and host clock drift removed); the receiver's constant output "
                   "latency (tens of ms on a ZED-F9P) is still in their times")
    log.append(f"GNSS fixes re-timed to their measurement: {int(known.sum())} fixes moved "
               f"{np.median(shift):.1f} ms earlier (median; arrival jitter median {v['jitter_median_ms']:.1f} ms, "
               f"p95 {v['jitter_p95_ms']:.1f} ms; host clock drift against UTC {v['drift_ppm']:.2f} ppm)")
    return ClockOffset(name=GNSS_LATENCY, kind="gnss_latency", stream="gnss",
                       reference="imu" if g.lag is not None and not g.fallback else "host",
                       offset_ns=int(g.latency_ns), confidence=float(g.confidence), method=g.method,
                       value=v, created_utc=now)


def sync_streams(session_path, reference: str = "stereo", max_gap_ms: float = MAX_GAP_MS,
                 camera_method: str = "auto", search_window_s: float = 30.0, max_track_gap_s: float = 5.0,
                 gnss_latency_s: float | None = None, progress=SILENT) -> SyncResult:
    """Estimate the clock offsets, put every stream on the host clock (the
    GNSS fixes at their measurement times: ``gnss_latency_s`` a known
    latency, None to estimate it against the IMU), geotag the newly timed
    frames and associate every stream with the reference stream; write it
    all to the session atomically. Running it again starts from the same
    arrival times (the trajectory's ``arrival_ns``)."""
    if camera_method not in CAMERA_METHODS:
        raise UserError(f"CAMERA_METHOD must be one of {', '.join(CAMERA_METHODS)}, not {camera_method!r}.")
    info = S.read_info(session_path)
    streams = S.frame_streams(session_path)
    if reference not in streams:
        raise UserError(f"The session has no frames_{reference} layer to use as reference; it has "
                        f"{', '.join('frames_' + s for s in streams) or 'no frame layer'}.")
    log, offsets, frame_updates, replace = [], [], {}, {}
    frames = {s: S.read_layer(session_path, S.frames_layer(s)) for s in streams}
    traj = S.read_layer(session_path, S.TRAJECTORY)
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    manifest = info.get("manifest", {})
    recording = info.get("recording")

    # --- the GNSS fixes' measurement times -------------------------------------------
    progress(0.02, "timing the GNSS fixes")
    gnss_row = _retime_gnss(session_path, traj, manifest, gnss_latency_s, now, log)
    if gnss_row is not None:
        offsets.append(gnss_row)
        replace[S.TRAJECTORY] = S.rewritable(traj, np.asarray(traj["lat"], float),
                                                   np.asarray(traj["lon"], float))

    # --- the camera without a shared clock ---------------------------------------
    progress(0.05, "estimating the camera clock")
    if "camera" in frames and "device_time_ns" in frames["camera"] and camera_method != "none" and recording:
        cam = frames["camera"]
        result = None
        if camera_method in ("auto", "audio"):
            result = _camera_offset_by_audio(recording, manifest, info, progress.sub(0.05, 0.35))
            if result is not None:
                lag = result.lag
                offsets.append(ClockOffset(name="audio_lag:camera", kind="audio_lag", stream="camera_audio",
                                           reference="audio_recorder", offset_ns=int(round(lag.lag_s * NS)),
                                           confidence=lag.confidence, method=lag.method,
                                           value=result.value, created_utc=now))
                log.append(f"audio lag camera vs recorder: {lag.lag_s:.6f} s ({lag.lag_samples:.1f} samples "
                           f"at {lag.rate} Hz), correlation {lag.confidence:.3f}, peak ratio {lag.sharpness:.1f}")
            elif camera_method == "audio":
                raise UserError("CAMERA_METHOD audio: the recording has no camera audio track and "
                                "recorder track with host time to align.")
        if result is None and camera_method in ("auto", "image"):
            if reference == "camera":
                raise UserError("The reference stream cannot be the camera being aligned.")
            result = _camera_offset_by_images(recording, manifest, frames[reference], cam, search_window_s,
                                              progress.sub(0.05, 0.35))
        if result is not None:
            off = int(result.offset_ns)
            host = np.asarray(cam["device_time_ns"], np.int64) - off
            lat, lon, flag, head = geotag(traj["host_time_ns"], traj["lat"], traj["lon"], host,
                                          max_gap_s=max_track_gap_s, heading=traj.get("heading"))
            frame_updates["camera"] = {"host_time_ns": host, "clock_offset_ns": np.full(len(host), off, np.int64),
                                       "geotag": flag, "heading": head}
            frames["camera"]["host_time_ns"] = host
            offsets.append(ClockOffset(name="clock:camera", kind="clock_offset", stream="camera",
                                       reference="host", offset_ns=off, confidence=float(result.confidence),
                                       method=result.method, value=result.value, created_utc=now))
            log.append(f"camera clock − host = {off / NS:.6f} s by {result.method} "
                       f"(confidence {result.confidence:.3f})")
            replace_geom = (lon, lat)
            frame_updates["camera"]["_geom"] = replace_geom

    # --- association --------------------------------------------------------------
    progress(0.4, "associating streams")
    ref = frames[reference]
    ref_t = np.asarray(ref["host_time_ns"], np.int64)
    ref_frame = np.asarray(ref["frame"], np.int64)
    targets = {s: (frames[s]["host_time_ns"], frames[s]["frame"]) for s in streams if s != reference}
    if len(traj["host_time_ns"]):
        targets["trajectory"] = (traj["host_time_ns"], np.asarray(traj["fid"]) if "fid" in traj else np.arange(len(traj["host_time_ns"])))
    try:
        imu = S.read_layer(session_path, S.IMU)
        targets["imu"] = (imu["host_time_ns"], imu["sample"])
    except UserError:
        pass
    sync_cols = {k: [] for k in S.SYNC_FIELDS}
    matched = {}
    for name, (t, ids) in targets.items():
        t = np.asarray(t, np.int64)
        known = t > 0
        if not known.any():
            log.append(f"{name}: no host times, not associated")
            continue
        a = associate(ref_t, t[known], max_gap_ms)
        ids_k = np.asarray(ids)[known]
        sync_cols["reference"].append(np.full(len(ref_t), reference, dtype=object))
        sync_cols["reference_frame"].append(ref_frame)
        sync_cols["reference_time_ns"].append(ref_t)
        sync_cols["stream"].append(np.full(len(ref_t), name, dtype=object))
        sync_cols["frame"].append(np.where(a.matched, ids_k[a.index], -1).astype(np.int64))
        sync_cols["time_ns"].append(t[known][a.index])
        sync_cols["gap_ms"].append(a.gap_ns / 1e6)
        sync_cols["matched"].append(a.matched)
        matched[name] = StreamMatch(matched=a.n_matched, total=len(ref_t))
        log.append(f"{name}: {a.n_matched}/{len(ref_t)} reference frames matched within {max_gap_ms:g} ms "
                   f"(median |gap| {np.median(np.abs(a.gap_ns)) / 1e6:.1f} ms)")
    sync = {k: np.concatenate(v) if v else np.zeros(0) for k, v in sync_cols.items()}
    for k in ("reference", "stream"):
        sync[k] = sync[k].astype(object)
    replace[S.SYNC] = (sync, None)
    if gnss_row is not None:       # the fixes moved in time: every interpolated geotag moves with them
        for name in streams:
            f = frames[name]
            if name in frame_updates or "geotag" not in f or not np.isin(f["geotag"], GEOTAG_INTERPOLATED).any():
                continue
            t = np.asarray(f["host_time_ns"], np.int64)
            redo = np.isin(f["geotag"], GEOTAG_INTERPOLATED) & (t > 0)
            lat, lon, flag, head = geotag(traj["host_time_ns"], traj["lat"], traj["lon"], np.where(redo, t, 0),
                                          max_gap_s=max_track_gap_s, heading=traj.get("heading"))
            new = dict(f)
            new["geotag"] = np.where(redo, flag, f["geotag"]).astype(object)
            lat = np.where(redo, lat, np.asarray(f["lat"], float))
            lon = np.where(redo, lon, np.asarray(f["lon"], float))
            if "heading" in f:
                new["heading"] = np.where(redo, head, np.asarray(f["heading"], float))
            replace[S.frames_layer(name)] = S.rewritable(new, lat, lon)
        log.append(f"geotags re-interpolated on the re-timed fixes: "
                   f"{', '.join(n for n in streams if S.frames_layer(n) in replace or n in frame_updates) or 'none'}")
    if "camera" in frame_updates:
        upd = frame_updates.pop("camera")
        lon, lat = upd.pop("_geom")
        replace[S.frames_layer("camera")] = S.rewritable({**frames["camera"], **upd}, lat, lon)
    progress(0.8, "writing the session")
    S.update_session(session_path, replace_layers=replace, calibration=[o.as_row() for o in offsets],
                     info={"sync": {"reference": reference, "max_gap_ms": max_gap_ms, "log": log}},
                     progress=progress.sub(0.8, 1.0))
    return SyncResult(reference=reference, matched=matched, offsets=offsets, log=log)
