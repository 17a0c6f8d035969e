"""When was a GNSS fix measured, on the host clock?

A recorder stamps each GNSS message with the host time at which its last byte
ARRIVED (``sensors.host_index``). The receiver measured the fix earlier: its
own time of measurement is known in UTC (``utc_ns``, from NAV-PVT's UTC fields
or the NMEA time), and

    arrival_i - utc_i = host_minus_utc(t_i) + latency + jitter_i

with ``host_minus_utc`` the host clock's offset from UTC (slowly drifting),
``latency`` the receiver's constant output delay plus the serial transfer of
the message, and ``jitter_i >= 0`` (scheduling, USB polling). Two steps:

1. ``lower_envelope``: the jitter is positive, so the line under all points
   (``arrival - utc`` over time, the supporting line of their lower convex
   hull at the middle of the ride: Moon, Skelly & Towsley 1999, the one-way
   delay skew estimator) is ``host_minus_utc(t) + latency`` with the jitter
   and the drift removed. The constant ``latency`` is NOT observable from the
   GNSS stream alone: a receiver that is 50 ms late looks like a host clock
   50 ms ahead.
2. ``latency_against_imu``: the IMU's host stamps are near-instant (USB
   serial, no receiver pipeline), and the IMU sees the same motion. The GNSS
   ground speed and course over ground, at candidate measurement times
   ``utc + envelope - L``, are compared with the IMU's integrated forward
   acceleration and turn rate over the same windows; the L of the least
   squared difference is the latency (a bias per channel is fitted too: an
   accelerometer offset, a slope, a gyro bias). Its standard error comes
   from the curvature of the cost. The IMU's own sample times are put on the
   host clock the same way (``lower_envelope`` of arrival minus its module
   time), less the serial transfer of the bytes before the stamped packet.

Honest limit: the result is the GNSS latency RELATIVE to the IMU's
measurement; the IMU's own remaining delay (the USB adapter's, ~0.5 ms, and
anything its firmware filter adds) stays in it. Without an IMU, or with too
little acceleration and turning to see a lag, only step 1 applies (the
jitter and drift go, the constant latency stays) and ``GnssTiming.fallback``
says why.

All times are integer ns on the host clock unless a name says otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NS = 1_000_000_000
G0 = 9.80665                    # m/s^2 per g (the WitMotion accelerometer's unit)

# lag search (s): a receiver's output latency plus the serial transfer; NMEA at 9600 baud
# can reach a few hundred ms
SEARCH_S = (-0.10, 0.60)
SEGMENT_S = 20.0                # motion segments are cut this long (a gyro/accel bias drifts)
MIN_SEGMENT_FIXES = 5
MIN_SPEED_MPS = 0.5             # GNSS speeds used from this speed (below, |velocity| is biased)
MIN_HEADING_SPEED_MPS = 2.0     # courses used from this speed (course noise ~ 0.05 m/s / v)
# A lag estimate with a larger standard error is not used. Not estimating is wrong by the
# whole latency (about 50 ms for the simulated ZED-F9P at 10 Hz over 115200 baud), so an
# estimate within +-25 ms is still the better time.
MAX_SIGMA_S = 0.025
MIN_FIXES = 30                  # fixes in motion (both channels together)
MAX_HULL_POINTS = 20_000        # lower_envelope reduces longer series to per-bin minima
WITMOTION_PACKET = 11           # bytes; the stamped accel packet follows the time packet


@dataclass
class Envelope:
    """``offset_ns(t) = intercept_ns + slope * (t - t_mid_ns)``: the line under
    the points ``(t, d)`` (d = arrival - own time)."""
    intercept_ns: float
    slope: float                # ns per ns (drift; 1e-6 = 1 ppm)
    t_mid_ns: int
    jitter_ns: np.ndarray       # d - line at each point (>= 0 but for rounding)

    def __call__(self, t_ns) -> np.ndarray:
        return self.intercept_ns + self.slope * (np.asarray(t_ns, np.int64) - self.t_mid_ns).astype(np.float64)


def lower_envelope(t_ns, d_ns) -> Envelope:
    """The supporting line of the lower convex hull of ``(t, d)`` at the mean
    time: the line ``a + b t`` with every point on or above it that is highest
    at the mean of ``t`` (the linear programme ``max sum(a + b t_i)``,
    ``a + b t_i <= d_i``, solved on the hull). One point: a constant."""
    t = np.asarray(t_ns, np.int64)
    d = np.asarray(d_ns, np.int64)
    if t.size == 0:
        raise ValueError("lower_envelope needs at least one point")
    order = np.argsort(t, kind="stable")
    ts, ds = t[order], d[order]
    t0 = int(ts[0])
    x = (ts - t0).astype(np.float64)
    y = (ds - int(ds.min())).astype(np.float64)
    mid = float(x.mean())
    if x.size > MAX_HULL_POINTS:
        # a long IMU stream: the lowest point of each of MAX_HULL_POINTS time bins (a hull
        # vertex that is not its bin's lowest differs from it by the drift over one bin)
        b = np.minimum((x / (x[-1] + 1) * MAX_HULL_POINTS).astype(np.int64), MAX_HULL_POINTS - 1)
        lo = np.lexsort((y, b))
        first = np.concatenate([[True], b[lo][1:] != b[lo][:-1]])
        pick = np.sort(lo[first])
        x, y = x[pick], y[pick]
    # lower hull (Andrew's monotone chain), points left to right
    hull = []
    for px, py in zip(x, y):
        while len(hull) >= 2:
            (ax, ay), (bx, by) = hull[-2], hull[-1]
            if (bx - ax) * (py - ay) - (by - ay) * (px - ax) <= 0:   # b is not below a-p
                hull.pop()
            else:
                break
        if hull and hull[-1][0] == px:          # the same time: keep the lower
            if py < hull[-1][1]:
                hull[-1] = (px, py)
            continue
        hull.append((px, py))
    slope = 0.0
    if len(hull) == 1:
        at_mid = hull[0][1]
    else:
        k = 0
        while k < len(hull) - 2 and hull[k + 1][0] < mid:
            k += 1
        (ax, ay), (bx, by) = hull[k], hull[k + 1]
        slope = (by - ay) / (bx - ax)
        at_mid = ay + slope * (mid - ax)
    t_mid = t0 + int(round(mid))
    env = Envelope(intercept_ns=float(ds.min()) + at_mid, slope=float(slope), t_mid_ns=t_mid,
                   jitter_ns=np.zeros(0))
    env.jitter_ns = (d - env(t)).astype(np.float64)
    return env


@dataclass
class LagEstimate:
    lag_s: float                # GNSS measurement = its floor arrival - lag_s (on the IMU's time line)
    sigma_s: float              # standard error (cost curvature, inflated for overlapping windows)
    correlation: float          # of the GNSS and IMU changes at the lag (0..1)
    channels: dict              # name -> {"fixes", "segments", "rms", "sigma_alone_ms"}
    edge: bool = False          # the minimum lies at the end of the search range


@dataclass
class GnssTiming:
    """The measurement times of the fixes on the host clock, and how they came about."""
    measured_ns: np.ndarray     # the fixes' measurement times on the host clock
    latency_ns: int             # the constant subtracted after the envelope (0 in a fallback)
    envelope: Envelope
    method: str
    confidence: float
    fallback: str = ""          # why the latency is not estimated ("" when it is)
    lag: LagEstimate | None = None
    imu_note: str = ""
    value: dict = field(default_factory=dict)


# ------------------------------------------------------------------ the IMU's times
def imu_measurement_times(imu: dict, baud: float | None = None) -> tuple[np.ndarray, str]:
    """Host times of the IMU samples' measurements: the module's own sample
    clock (``device_time_s``) put on the host clock by ``lower_envelope``,
    less the serial transfer of the two packets up to the stamped accel
    packet. Without module times, the arrival stamps as they are."""
    host = np.asarray(imu["host_time_ns"], np.int64)
    dev = np.asarray(imu.get("device_time_s", np.full(len(host), np.nan)), np.float64)
    ok = (host > 0) & np.isfinite(dev)
    if ok.sum() < 10:
        return host, "IMU without module times: its arrival stamps used as measurement times"
    dev_ns = np.full(len(host), -1, np.int64)
    # the module times are seconds since 1970 in float64: whole ns relative to the first
    d0 = float(dev[ok][0])
    dev_ns[ok] = int(round(d0 * 1e9)) + np.rint((dev[ok] - d0) * 1e9).astype(np.int64)
    env = lower_envelope(dev_ns[ok], host[ok] - dev_ns[ok])
    transfer_ns = int(round(2 * WITMOTION_PACKET * 10.0 / float(baud) * NS)) if baud else 0
    out = host.copy()
    out[ok] = dev_ns[ok] + np.rint(env(dev_ns[ok])).astype(np.int64) - transfer_ns
    note = (f"IMU sample times from its module clock (arrival jitter median "
            f"{np.median(env.jitter_ns) / 1e6:.1f} ms removed"
            + (f", {transfer_ns / 1e6:.1f} ms serial transfer at {baud:g} baud" if baud else "") + ")")
    return out, note


# ------------------------------------------------------------------ the lag
def forward_acceleration(ax_g, pitch_deg=None) -> np.ndarray:
    """The rig's forward acceleration (m/s^2) from the accelerometer's x (g): the
    specific force there is ``a cos(pitch) - g sin(pitch)`` (pitch positive nose
    down, witmotion.py's frame), so the gravity that a tilt of a few tenths of a
    degree leaks into x (0.05 m/s^2, as much as the rig's own acceleration
    changes over a second) is taken out with the module's pitch."""
    ax = np.asarray(ax_g, float)
    if pitch_deg is None:
        return ax * G0
    p = np.radians(np.asarray(pitch_deg, float))
    p = np.where(np.isfinite(p), p, 0.0)
    return G0 * (ax + np.sin(p)) / np.cos(p)


def motion_segments(t_s, ok, max_gap_s: float, max_len_s: float = SEGMENT_S) -> np.ndarray:
    """Segment id of each fix (-1: not used): runs of usable fixes without a
    gap over ``max_gap_s``, cut every ``max_len_s``; runs under
    ``MIN_SEGMENT_FIXES`` fixes dropped."""
    seg = np.full(len(t_s), -1, np.int64)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return seg
    new_run = np.ones(idx.size, bool)
    new_run[1:] = (np.diff(idx) > 1) | (np.diff(t_s[idx]) > max_gap_s)
    run = np.cumsum(new_run) - 1
    start = t_s[idx][new_run][run]
    piece = np.floor((t_s[idx] - start) / max_len_s).astype(np.int64)
    key = run * 1_000_000 + piece
    _, ids, counts = np.unique(key, return_inverse=True, return_counts=True)
    good = counts[ids] >= MIN_SEGMENT_FIXES
    _, ids2 = np.unique(ids[good], return_inverse=True)
    seg[idx[good]] = ids2
    return seg


def _detrended(y, t, seg, nseg):
    """``y`` less a line in ``t`` fitted per segment (the IMU integral's
    offset and its bias's drift)."""
    n = np.bincount(seg, minlength=nseg).astype(float)
    tm = np.bincount(seg, t, nseg) / n
    ym = np.bincount(seg, y, nseg) / n
    dt, dy = t - tm[seg], y - ym[seg]
    sxx = np.bincount(seg, dt * dt, nseg)
    beta = np.bincount(seg, dt * dy, nseg) / np.where(sxx > 0, sxx, 1.0)
    return dy - beta[seg] * dt


def latency_against_imu(fix_floor_ns, speed, heading, imu_t_ns, imu_accel_mps2, imu_wz_dps,
                        search_s=SEARCH_S) -> LagEstimate | None:
    """The lag L (s) for which the GNSS speed and course at times
    ``fix_floor_ns - L`` best match the IMU's forward acceleration and turn
    rate integrated on its own time line. ``None`` when no stretch of motion
    overlaps the IMU.

    Model per channel and motion segment (``motion_segments``: between stops,
    at most ``SEGMENT_S`` long): ``q_gnss(t) = Q(t - L) + c + b t`` with Q
    the IMU's cumulative integral (speed from the forward acceleration,
    course from ``-wz``: WitMotion's z is up, a course is clockwise) and
    ``c + b t`` the integral's unknown start and its sensor bias. Least
    squares over L (weighting each channel by its residual variance) on a
    5 ms, then 0.25 ms grid, refined by a parabola; the standard error from
    the cost's curvature, inflated by the residuals' autocorrelation."""
    tf = np.asarray(fix_floor_ns, np.int64)
    it = np.asarray(imu_t_ns, np.int64)
    keep = it > 0
    it = it[keep]
    if tf.size < MIN_SEGMENT_FIXES or it.size < 10:
        return None
    t_ref = int(tf[0])
    ts = (tf - t_ref) / NS
    ti = (it - t_ref) / NS
    order = np.argsort(ti, kind="stable")
    ti = ti[order]
    gap = 3.0 / _fix_rate(ts)
    spd = np.asarray(speed, float)
    head = np.asarray(heading, float)
    inside = (ts - search_s[1] >= ti[0]) & (ts - search_s[0] <= ti[-1])
    ch = {}
    for name, rate, q, ok in (
            ("speed", np.asarray(imu_accel_mps2, float)[keep][order], spd,
             inside & np.isfinite(spd) & (spd >= MIN_SPEED_MPS)),
            ("course", -np.asarray(imu_wz_dps, float)[keep][order], head,
             inside & np.isfinite(head) & np.isfinite(spd) & (spd >= MIN_HEADING_SPEED_MPS))):
        seg = motion_segments(ts, ok, gap)
        use = seg >= 0
        if not use.any():
            continue
        r = np.where(np.isfinite(rate), rate, 0.0)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(ti))])
        y = q[use]
        if name == "course":             # unwrap within each segment
            y = np.degrees(np.unwrap(np.radians(y)))
        ch[name] = {"t": ts[use], "y": y, "seg": seg[use], "nseg": int(seg.max()) + 1, "cum": cum}
    if not ch:
        return None

    def residual(c, lag):
        pred = np.interp(c["t"] - lag, ti, c["cum"])
        return _detrended(c["y"] - pred, c["t"], c["seg"], c["nseg"]), pred

    coarse = np.arange(search_s[0], search_s[1] + 1e-9, 0.005)
    for c in ch.values():
        c["costs"] = np.array([np.sum(residual(c, L)[0] ** 2) for L in coarse])
        res, _ = residual(c, coarse[int(np.argmin(c["costs"]))])
        dof = max(res.size - 2 * c["nseg"] - 1, 1)
        c["sigma2"] = max(float(np.sum(res ** 2)) / dof, 1e-12)

    def total(lag):
        return sum(float(np.sum(residual(c, lag)[0] ** 2)) / c["sigma2"] for c in ch.values())

    costs = sum(c["costs"] / c["sigma2"] for c in ch.values())
    k = int(np.argmin(costs))
    step = 0.00025
    fine = np.arange(coarse[k] - 0.006, coarse[k] + 0.006 + 1e-9, step)
    fc = np.array([total(L) for L in fine])
    m = int(np.argmin(fc))
    lag = float(fine[m])
    if 0 < m < len(fine) - 1:
        den = fc[m - 1] - 2 * fc[m] + fc[m + 1]
        if den > 0:
            lag += 0.5 * step * (fc[m - 1] - fc[m + 1]) / den
    h = 0.004
    curv = (total(lag - h) - 2 * total(lag) + total(lag + h)) / (h * h)
    info, p_all, o_all, inflate = {}, [], [], []
    for name, c in ch.items():
        res, pred = residual(c, lag)
        w = 1.0 / np.sqrt(c["sigma2"])
        p_all.append(_detrended(pred, c["t"], c["seg"], c["nseg"]) * w)
        o_all.append(_detrended(c["y"], c["t"], c["seg"], c["nseg"]) * w)
        f = _autocorrelation_factor(res, c["seg"])
        inflate.append((res.size, f))
        alone = np.array([np.sum(residual(c, L)[0] ** 2) for L in (lag - h, lag, lag + h)]) / c["sigma2"]
        cc = (alone[0] - 2 * alone[1] + alone[2]) / (h * h)
        info[name] = {"fixes": int(res.size), "segments": c["nseg"], "rms": float(np.sqrt(np.mean(res ** 2))),
                      "sigma_alone_ms": float(np.sqrt(2.0 / cc * f) * 1e3) if cc > 0 else None}
    factor = sum(n * f for n, f in inflate) / sum(n for n, _ in inflate)
    sigma = float(np.sqrt(2.0 / curv * factor)) if curv > 0 else float("inf")
    p, o = np.concatenate(p_all), np.concatenate(o_all)
    corr = float(np.dot(p, o) / (np.linalg.norm(p) * np.linalg.norm(o) + 1e-12))
    edge = not (coarse[0] + 0.005 < lag < coarse[-1] - 0.005)
    return LagEstimate(lag_s=lag, sigma_s=sigma, correlation=max(corr, 0.0), channels=info, edge=edge)


def _autocorrelation_factor(res, seg, max_lag: int = 20) -> float:
    """1 + 2 sum(rho_k) of the residuals within segments (the variance
    inflation of a mean of correlated errors), at least 1."""
    f = 1.0
    for k in range(1, max_lag + 1):
        same = seg[k:] == seg[:-k]
        if same.sum() < 10:
            break
        rho = float(np.dot(res[k:][same], res[:-k][same]) / np.dot(res, res) * res.size / same.sum())
        if rho <= 0.05:
            break
        f += 2 * rho
    return f


def _fix_rate(ts):
    d = np.diff(ts)
    d = d[d > 0]
    return 1.0 / float(np.median(d)) if d.size else 1.0


# ------------------------------------------------------------------ the whole estimate
def gnss_timing(arrival_ns, utc_ns, speed=None, heading=None, imu: dict | None = None,
                imu_baud: float | None = None, latency_s: float | None = None) -> GnssTiming | None:
    """Measurement times of GNSS fixes on the host clock from their arrival
    stamps and their own UTC times (see the module's docstring). ``imu``: the
    session's ``imu`` columns (``host_time_ns``, ``ax``, ``wz``,
    ``device_time_s``); ``latency_s``: a known latency instead of the
    estimate. ``None`` when the track is timed by UTC itself (no host index:
    nothing to correct) or has no UTC."""
    arr = np.asarray(arrival_ns, np.int64)
    utc = np.asarray(utc_ns, np.int64)
    ok = (arr > 0) & (utc > 0)
    if ok.sum() < 2 or np.all(arr[ok] == utc[ok]):
        return None
    env = lower_envelope(utc[ok], arr[ok] - utc[ok])
    floor = utc + np.rint(env(utc)).astype(np.int64)     # arrival without jitter and drift
    n = int(ok.sum())
    value = {"host_minus_utc_plus_latency_ns": int(round(env.intercept_ns)),
             "drift_ppm": env.slope * 1e6, "jitter_median_ms": float(np.median(env.jitter_ns)) / 1e6,
             "jitter_p95_ms": float(np.percentile(env.jitter_ns, 95)) / 1e6, "fixes": n}
    if latency_s is not None:
        lat_ns = int(round(float(latency_s) * NS))
        value.update(latency_s=float(latency_s))
        return GnssTiming(measured_ns=floor - lat_ns, latency_ns=lat_ns, envelope=env,
                          method="lower envelope + given latency", confidence=1.0, value=value)
    reason, lag, note = "", None, ""
    if imu is None or len(imu.get("host_time_ns", [])) == 0:
        reason = "no IMU in the session"
    elif not {"ax", "wz"} <= set(imu):
        reason = "the IMU has no accelerometer/gyro columns"
    else:
        imu_t, note = imu_measurement_times(imu, imu_baud)
        lag = latency_against_imu(floor[ok], np.asarray(speed, float)[ok] if speed is not None else np.full(n, np.nan),
                                  np.asarray(heading, float)[ok] if heading is not None else np.full(n, np.nan),
                                  imu_t, forward_acceleration(imu["ax"], imu.get("pitch")), imu["wz"])
        if lag is None:
            reason = "no GNSS speed or course change overlaps the IMU"
        elif sum(c["fixes"] for c in lag.channels.values()) < MIN_FIXES:
            reason = (f"too little motion ({sum(c['fixes'] for c in lag.channels.values())} fixes in "
                      f"motion, {MIN_FIXES} needed)")
        elif lag.edge:
            reason = f"the best lag {lag.lag_s * 1e3:.0f} ms is at the end of the search range"
        elif not lag.sigma_s <= MAX_SIGMA_S:
            reason = (f"too few speed changes and turns to see the lag (standard error "
                      f"{lag.sigma_s * 1e3:.1f} ms > {MAX_SIGMA_S * 1e3:.0f} ms)")
    if lag is not None:
        value.update(imu_lag_s=lag.lag_s, sigma_ms=lag.sigma_s * 1e3, correlation=lag.correlation,
                     channels=lag.channels, segment_s=SEGMENT_S)
    if reason:
        value.update(fallback=reason, latency_s=0.0)
        return GnssTiming(measured_ns=floor, latency_ns=0, envelope=env,
                          method="lower envelope only (latency not estimated)", confidence=0.0,
                          fallback=reason, lag=lag, imu_note=note, value=value)
    lat_ns = int(round(lag.lag_s * NS))
    value.update(latency_s=lag.lag_s)
    # 1 with no uncertainty, 0 at the largest standard error still used
    confidence = float(max(0.0, 1.0 - lag.sigma_s / MAX_SIGMA_S))
    return GnssTiming(measured_ns=floor - lat_ns, latency_ns=lat_ns, envelope=env,
                      method="lower envelope + IMU speed/course lag", confidence=confidence,
                      lag=lag, imu_note=note, value=value)
