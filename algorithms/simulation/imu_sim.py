"""Simulated WitMotion HWT901B on a level e-scooter: the module's byte stream
(time, accel, gyro, angle and magnetometer packets per sample, through
``algorithms.sensors.witmotion.encode_packets``) and the host-time index of
the chunks a USB-serial adapter delivers.

Frames and signs (see witmotion.py): sensor X forward, Y left, Z up; angles
are a yaw-pitch-roll (Z-Y-X) Euler set, right-handed about those axes, so
**WitMotion yaw is counter-clockwise positive** and zero at magnetic north,
while a heading/course is clockwise from north:

    yaw_deg = wrap180(-(heading_deg - declination_deg))

Physics of the level scooter (roll/pitch only small vibration): forward
acceleration dv/dt on X, centripetal v*omega_z on Y (a left turn has
omega_z > 0 and pulls toward +Y), gravity reaction +1 g on Z; the gyro's Z is
d(yaw)/dt. Specific force in the sensor frame is
``Rx(roll)^T Ry(pitch)^T [a_fwd, a_lat, g]``; magnetometer is the local field
(horizontal ``mag_h_ut`` toward magnetic north, vertical ``mag_v_ut`` down)
rotated into the sensor frame, in counts of ``1/mag_counts_per_ut`` uT (the
simulator's assumption: real WitMotion magnetometer counts are uncalibrated).

Clocks: the module samples on its own oscillator (``drift_ppm``) and stamps
time packets with its RTC (UTC + ``device_time_offset_s``); the UART sends
each sample's 55 bytes back to back at ``baud``; the host reads the adapter
every 5-20 ms (``chunk_ms``) and receives at UTC + ``host_offset_s`` +
``usb_latency_s``.
"""
from __future__ import annotations

import numpy as np

from ..sensors import witmotion as wm
from ..sensors.host_index import byte_index_from_chunks, host_time_of_messages

ORDER = ("time", "accel", "gyro", "angle", "mag")
SAMPLE_BYTES = wm.PACKET_LEN * len(ORDER)


def wrap180(a):
    return (np.asarray(a, dtype=np.float64) + 180.0) % 360.0 - 180.0


def heading_to_yaw(heading_deg, declination_deg: float = 0.0):
    """Compass heading (clockwise from true north) -> WitMotion yaw
    (counter-clockwise from magnetic north), degrees in [-180, 180)."""
    return wrap180(-(np.asarray(heading_deg, dtype=np.float64) - declination_deg))


def yaw_to_heading(yaw_deg, declination_deg: float = 0.0):
    """WitMotion yaw -> compass heading (clockwise from true north), [0, 360)."""
    return np.mod(-np.asarray(yaw_deg, dtype=np.float64) + declination_deg, 360.0)


def _gm(rng, n, dt, sigma, tau):
    x = np.empty(n)
    if n == 0:
        return x
    phi = np.exp(-dt / tau)
    q = sigma * np.sqrt(1 - phi * phi)
    w = rng.normal(0, 1, n)
    x[0] = sigma * w[0]
    for k in range(1, n):
        x[k] = phi * x[k - 1] + q * w[k]
    return x


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def simulate_imu(t_s, heading_deg, speed_mps, rate_hz: float = 100.0, seed: int = 0, *,
                 host_epoch_ns: int = 0, host_offset_s: float = 0.0,
                 device_time_offset_s: float = 0.0,
                 drift_ppm: float = 0.0, baud: int = 115200,
                 chunk_ms: tuple[float, float] = (5.0, 20.0), usb_latency_s: float = 0.0005,
                 declination_deg: float = 0.0, temp_c: float = 24.0,
                 accel_noise_g: float = 0.008, gyro_noise_dps: float = 0.06,
                 angle_noise_deg: float = 0.05, vibration_deg: float = 0.3,
                 mag_h_ut: float = 15.5, mag_v_ut: float = 48.0, mag_counts_per_ut: float = 10.0,
                 mag_noise_counts: float = 3.0, version: int = 0x2F4):
    """Simulate the module's output along a trajectory.

    *t_s* (seconds, increasing), *heading_deg* (clockwise from true north),
    *speed_mps*: the truth at any rate; interpolated to the IMU's samples.
    True time is ``host_epoch_ns / 1e9 + t_s`` (default epoch 0: *t_s* are
    Unix seconds); the host receives at true time + ``host_offset_s`` + the
    serial/USB delays; the module's RTC reads true time +
    ``device_time_offset_s``.

    Returns ``(data, index, truth)``: *data* the byte stream, *index* (N, 3)
    int64 ``host_time_ns, offset, length`` per chunk read, *truth* a dict of
    per-sample arrays: ``t_s`` (true sample time), ``device_time_s`` (as in
    the time packet), ``offset`` (stream offset of the sample's first packet),
    ``host_time_ns`` (arrival of its last byte), ``heading_deg``, ``speed_mps``,
    ``yaw_rate_dps``, the encoded (noisy, pre-quantisation) ``accel_g``,
    ``gyro_dps``, ``angle_deg`` (roll, pitch, yaw), ``mag`` (counts),
    ``temp_c``, their noise-free ``*_clean`` versions and ``gyro_z_dps``
    (the true turn rate about the sensor's z). The truth is JSON-ready
    (lists, full precision), as it goes into the simulator's truth file.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be an increasing 1-D array of at least 2 times")
    if float(baud) / 10.0 < SAMPLE_BYTES * rate_hz:
        raise ValueError(f"{baud} baud cannot carry {SAMPLE_BYTES} bytes at {rate_hz} Hz")
    rng = np.random.default_rng(seed)
    true_rate = rate_hz * (1.0 + drift_ppm * 1e-6)
    n = int(np.floor((t[-1] - t[0]) * true_rate)) + 1
    k = np.arange(n)
    ts = t[0] + k / true_rate
    dev_t = host_epoch_ns / 1e9 + t[0] + device_time_offset_s + k / rate_hz

    head_u = np.interp(ts, t, np.degrees(np.unwrap(np.radians(np.asarray(heading_deg, float)))))
    v = np.interp(ts, t, np.asarray(speed_mps, float))
    yaw_u = -(head_u - declination_deg)                     # continuous yaw, deg
    yaw_rate = np.gradient(yaw_u, ts) if n > 1 else np.zeros(n)   # deg/s
    a_fwd = np.gradient(v, ts) if n > 1 else np.zeros(n)          # m/s^2
    a_lat = v * np.radians(yaw_rate)

    dt = 1.0 / true_rate
    roll = _gm(rng, n, dt, vibration_deg, 1.5)
    pitch = _gm(rng, n, dt, vibration_deg, 1.5)
    roll_rate = np.gradient(roll, ts) if n > 1 else np.zeros(n)
    pitch_rate = np.gradient(pitch, ts) if n > 1 else np.zeros(n)

    r_t = np.swapaxes(_rot_x(np.radians(roll)), -1, -2) @ np.swapaxes(_rot_y(np.radians(pitch)), -1, -2)
    f_lvl = np.stack([a_fwd / wm.G0, a_lat / wm.G0, np.ones(n)], axis=-1)
    acc_clean = np.einsum("nij,nj->ni", r_t, f_lvl)
    gyro_clean = np.stack([roll_rate, pitch_rate, yaw_rate], axis=-1)
    angle_clean = np.stack([roll, pitch, wrap180(yaw_u)], axis=-1)
    yr = np.radians(yaw_u)
    m_lvl = np.stack([mag_h_ut * np.cos(yr), -mag_h_ut * np.sin(yr), np.full(n, -mag_v_ut)], -1)
    mag_clean = np.einsum("nij,nj->ni", r_t, m_lvl) * mag_counts_per_ut
    temp = temp_c + 0.5 * np.sin(2 * np.pi * (ts - t[0]) / 900.0)

    acc = acc_clean + rng.normal(0, accel_noise_g, (n, 3))
    gyro = gyro_clean + rng.normal(0, gyro_noise_dps, (n, 3))
    angle = angle_clean + rng.normal(0, angle_noise_deg, (n, 3))
    angle[:, 2] = wrap180(angle[:, 2])
    mag = mag_clean + rng.normal(0, mag_noise_counts, (n, 3))

    data = wm.encode_packets(device_time_s=dev_t, accel_g=acc, gyro_dps=gyro, angle_deg=angle,
                             mag=mag, temp_c=temp, version=version, order=ORDER)

    # UART: sample k's bytes go out back to back from ts[k]; byte j of the
    # sample is complete at ts[k] + (j + 1) * byte_time. The host reads the
    # adapter at random 5-20 ms intervals and gets what is complete by then.
    byte_t = 10.0 / baud
    gaps = rng.uniform(chunk_ms[0], chunk_ms[1], int((ts[-1] - ts[0]) / (chunk_ms[0] / 1000)) + 8) / 1000.0
    reads = ts[0] + np.cumsum(gaps)
    last_done = ts[-1] + SAMPLE_BYTES * byte_t
    reads = reads[: int(np.searchsorted(reads, last_done)) + 1]
    ks = np.searchsorted(ts, reads, side="right") - 1
    partial = np.clip(np.floor((reads - ts[np.clip(ks, 0, None)]) / byte_t), 0, SAMPLE_BYTES)
    done = np.where(ks >= 0, ks * SAMPLE_BYTES + partial, 0).astype(np.int64)
    done = np.minimum(np.maximum.accumulate(done), len(data))
    lengths = np.diff(np.concatenate([[0], done]))
    keep = lengths > 0
    # integer ns from a whole-ns base: float64 seconds since 1970 hold only
    # ~0.25 us; keep the fractions relative to the first sample
    base_ns = int(host_epoch_ns) + int(round(ts[0] * 1e9)) + int(round(host_offset_s * 1e9))
    host_ns = base_ns + np.rint((reads[keep] - ts[0] + usb_latency_s
                                 + rng.uniform(0, 0.0002, int(keep.sum()))) * 1e9).astype(np.int64)
    host_ns = np.maximum.accumulate(host_ns)
    index = byte_index_from_chunks(host_ns, lengths[keep])

    offsets = k * SAMPLE_BYTES
    truth = {
        "t_s": ts, "device_time_s": dev_t, "offset": offsets,
        "host_time_ns": host_time_of_messages(index, start=offsets, length=SAMPLE_BYTES),
        "heading_deg": np.mod(head_u, 360.0), "speed_mps": v, "yaw_rate_dps": yaw_rate,
        "accel_g": acc, "gyro_dps": gyro, "angle_deg": angle, "mag": mag, "temp_c": temp,
        "accel_g_clean": acc_clean, "gyro_dps_clean": gyro_clean,
        "angle_deg_clean": angle_clean, "mag_clean": mag_clean,
        "gyro_z_dps": gyro_clean[:, 2],
    }
    truth = {k: np.asarray(v).tolist() for k, v in truth.items()}
    truth["config"] = {
        "rate_hz": rate_hz, "seed": seed, "host_epoch_ns": int(host_epoch_ns),
        "host_offset_s": host_offset_s, "device_time_offset_s": device_time_offset_s,
        "drift_ppm": drift_ppm, "baud": baud, "declination_deg": declination_deg,
        "mag_counts_per_ut": mag_counts_per_ut, "order": list(ORDER),
        "yaw_convention": "counter-clockwise positive from magnetic north; "
                          "yaw = -(heading - declination)"}
    return data, index, truth
