"""Simulated u-blox ZED-F9P output: UBX NAV-PVT and NMEA (GGA, RMC, VTG)
byte streams of a noisy trajectory, built with the protocol libraries
(pyubx2, pynmeagps) exactly as a receiver would send them, plus the host-time
index a recorder writes for each message.

Error model (per axis east/north/up, metres): a first-order Gauss-Markov
process (correlation time ``corr_time_s``: the slowly wandering multipath /
atmosphere error of a standalone fix) plus white noise. ``noise_m`` is the
horizontal RMS (2D), so each horizontal axis has sigma ``noise_m / sqrt(2)``;
80 % of the variance is correlated, 20 % white.

Clocks: epochs are on the receiver's measurement grid (multiples of the
measurement period in GPS time, which, leap seconds being whole, is also a
UTC grid). GPS time = UTC + ``leap_seconds`` (18 s since 2017-01-01).
The host receives each message at UTC + ``host_offset_s`` + ``latency_s``
+ jitter (exponential, mean ``jitter_s``) + serial transfer of the bytes sent
so far in the epoch (NAV-PVT first, then GGA, RMC, VTG on the same port).
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np

GPS_EPOCH_UNIX_S = 315_964_800          # 1980-01-06T00:00:00Z in Unix seconds
WEEK_MS = 604_800_000
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
KNOTS_PER_MPS = 3600.0 / 1852.0


@dataclass
class GnssStreams:
    """What the simulated receiver sent and what was true.

    ``ubx``/``nmea``: the byte streams; ``ubx_index``/``nmea_index``: (N, 3)
    int64 rows ``host_time_ns, offset, length``, one per message;
    ``epochs``: per-epoch arrays (truth and the values actually encoded);
    ``config``: the parameters used.
    """
    ubx: bytes
    nmea: bytes
    ubx_index: np.ndarray
    nmea_index: np.ndarray
    epochs: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)

    def write(self, gnss_dir) -> dict:
        """Write the streams and their indexes into *gnss_dir* (see
        ``write_gnss_files``)."""
        return write_gnss_files(self, gnss_dir)

    def truth(self) -> dict:
        """JSON-ready truth: the per-epoch arrays as lists, and the config."""
        return {"epochs": {k: np.asarray(v).tolist() for k, v in self.epochs.items()},
                "config": dict(self.config)}


def _radii(lat_deg):
    s = np.sin(np.radians(lat_deg))
    w = np.sqrt(1.0 - WGS84_E2 * s * s)
    r_n = WGS84_A / w                               # prime vertical
    r_m = WGS84_A * (1.0 - WGS84_E2) / w ** 3       # meridian
    return r_m, r_n


def _gauss_markov(rng, n, dt, sigma, tau):
    x = np.empty(n)
    if n == 0:
        return x
    phi = np.exp(-dt / tau) if tau > 0 else 0.0
    q = sigma * np.sqrt(1.0 - phi * phi)
    x[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, 1.0, n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + q * w[k]
    return x


def _scaled(raw: int, scale: float) -> float:
    """The float to hand pyubx2 so that it stores exactly *raw* counts
    (pyubx2 truncates value/scale toward zero: nudge half a count outward)."""
    return (raw + (0.5 if raw >= 0 else -0.5)) * scale


def _strictly_increasing(t_ns: np.ndarray) -> np.ndarray:
    k = np.arange(t_ns.size, dtype=np.int64)
    return np.maximum.accumulate(t_ns - k) + k


def utc_to_gps_ms(unix_ms, leap_seconds: int = 18):
    """Unix (UTC) milliseconds -> (GPS week, iTOW ms)."""
    g = np.asarray(unix_ms, dtype=np.int64) - GPS_EPOCH_UNIX_S * 1000 + leap_seconds * 1000
    return g // WEEK_MS, g % WEEK_MS


def gps_to_utc_s(week, itow_ms, leap_seconds: int = 18):
    """GPS week + iTOW (ms) -> Unix (UTC) seconds."""
    return (np.asarray(week, np.int64) * WEEK_MS + np.asarray(itow_ms, np.int64)) / 1000.0 \
        + GPS_EPOCH_UNIX_S - leap_seconds


def simulate_gnss(t_utc_s, lat, lon, alt, speed_mps, course_deg, rate_hz: float = 1.0,
                  noise_m: float = 1.1, seed: int = 0, host_offset_s: float = 0.0,
                  latency_s: float = 0.03, *, nofix_epochs: int = 0,
                  leap_seconds: int = 18, geoid_sep_m: float = 18.0,
                  corr_time_s: float = 60.0, noise_vertical_m: float | None = None,
                  velocity_noise_mps: float = 0.05, jitter_s: float = 0.002,
                  baud: int = 115200, talker: str = "GN",
                  nano_jitter_ns: int = 500_000) -> GnssStreams:
    """Simulate what a ZED-F9P sends along a true trajectory.

    Truth: *t_utc_s* (Unix seconds, UTC, increasing), *lat*/*lon* (deg,
    WGS84), *alt* (m above mean sea level), *speed_mps*, *course_deg*
    (clockwise from true north), sampled at any rate; they are interpolated
    to the receiver's epochs (every ``1/rate_hz`` s inside the truth's time
    span). The ellipsoidal height is ``alt + geoid_sep_m``.

    As on a real receiver, the solution time is a little off the epoch grid
    (receiver clock bias, up to +-``nano_jitter_ns``): NAV-PVT carries the
    grid second in its UTC fields and the signed offset in ``nano`` (so
    ``nano`` may be negative: 11:34:59 with nano -361668 is
    11:34:58.999638332), while ``iTOW`` and the NMEA times are the grid.

    The first *nofix_epochs* epochs are a cold start: fixType 0, no
    position (UBX lat/lon/height 0, NMEA fields empty), valid UTC time.

    Returns a :class:`GnssStreams`; ``epochs`` holds per epoch: ``t_utc_s``,
    ``unix_ms``, ``gps_week``, ``itow_ms``, ``fix_type``, ``num_sv``,
    ``true_lat``/``true_lon``/``true_alt``, the encoded ``lat``/``lon``
    (1e-7 deg), ``alt`` (hMSL, mm) and ``height`` (m), the errors
    ``err_e_m``/``err_n_m``/``err_u_m``, ``vel_n``/``vel_e``/``vel_d``,
    ``speed_mps``, ``course_deg`` (as encoded), ``h_acc_m``, ``v_acc_m``,
    ``host_time_ns`` (of the NAV-PVT message).
    """
    try:
        from pyubx2 import UBXMessage, GET
        from pynmeagps import NMEAMessage
    except ImportError as err:  # pragma: no cover
        raise ImportError("simulate_gnss needs pyubx2 and pynmeagps "
                          "(pip install pyubx2 pynmeagps)") from err

    t = np.asarray(t_utc_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t_utc_s must be an increasing 1-D array of at least 2 times")
    period_ms = int(round(1000.0 / rate_hz))
    if period_ms <= 0:
        raise ValueError("rate_hz too high")
    k0 = int(np.ceil(t[0] * 1000.0 / period_ms))
    k1 = int(np.floor(t[-1] * 1000.0 / period_ms))
    unix_ms = np.arange(k0, k1 + 1, dtype=np.int64) * period_ms
    n = unix_ms.size
    te = unix_ms / 1000.0
    rng = np.random.default_rng(seed)

    true_lat = np.interp(te, t, np.asarray(lat, float))
    true_lon = np.interp(te, t, np.asarray(lon, float))
    true_alt = np.interp(te, t, np.asarray(alt, float))
    spd = np.interp(te, t, np.asarray(speed_mps, float))
    crs = np.mod(np.degrees(np.interp(te, t, np.unwrap(np.radians(np.asarray(course_deg, float))))), 360.0)
    fix = np.arange(n) >= nofix_epochs
    fix_type = np.where(fix, 3, 0).astype(np.int64)

    # position error
    dt = period_ms / 1000.0
    s_h = noise_m / np.sqrt(2.0)
    s_v = (1.5 * noise_m) if noise_vertical_m is None else noise_vertical_m
    err = []
    for s in (s_h, s_h, s_v):
        err.append(_gauss_markov(rng, n, dt, np.sqrt(0.8) * s, corr_time_s)
                   + rng.normal(0.0, np.sqrt(0.2) * s, n))
    err_e, err_n, err_u = err
    r_m, r_n = _radii(true_lat)
    lat_raw = np.rint((true_lat + np.degrees(err_n / r_m)) * 1e7).astype(np.int64)
    lon_raw = np.rint((true_lon + np.degrees(err_e / (r_n * np.cos(np.radians(true_lat))))) * 1e7).astype(np.int64)
    hmsl_mm = np.rint((true_alt + err_u) * 1000.0).astype(np.int64)
    height_mm = hmsl_mm + int(round(geoid_sep_m * 1000.0))

    # velocity (NED) and derived speed / heading of motion
    vn = spd * np.cos(np.radians(crs)) + rng.normal(0, velocity_noise_mps, n)
    ve = spd * np.sin(np.radians(crs)) + rng.normal(0, velocity_noise_mps, n)
    vd = (-np.gradient(true_alt, te) if n > 1 else np.zeros(n)) + rng.normal(0, velocity_noise_mps, n)
    vn_mm = np.rint(vn * 1000).astype(np.int64)
    ve_mm = np.rint(ve * 1000).astype(np.int64)
    vd_mm = np.rint(vd * 1000).astype(np.int64)
    gspeed_mm = np.rint(np.hypot(vn_mm, ve_mm)).astype(np.int64)
    head_raw = np.rint(np.mod(np.degrees(np.arctan2(ve_mm, vn_mm)), 360.0) * 1e5).astype(np.int64) % 36_000_000
    head_acc_raw = np.rint(np.clip(np.degrees(velocity_noise_mps / np.maximum(spd, 0.05)), 0.5, 180.0) * 1e5).astype(np.int64)

    # reported accuracies and constellation
    wobble = 1.0 + 0.15 * np.sin(2 * np.pi * te / 97.0 + rng.uniform(0, 6.3))
    hacc_mm = np.rint(noise_m * 1000 * wobble).astype(np.int64)
    vacc_mm = np.rint(s_v * 1000 * wobble).astype(np.int64)
    num_sv = np.clip(np.rint(18 + np.cumsum(rng.integers(-1, 2, n)) * 0.3), 8, 30).astype(np.int64)
    pdop = np.rint((1.1 + 0.4 * wobble) * 100).astype(np.int64)
    hdop = np.round(0.55 * pdop / 100.0, 2)
    sacc_mm = np.rint(np.full(n, velocity_noise_mps * 1500)).astype(np.int64)
    tacc_ns = rng.integers(15, 40, n)
    nano_ns = (unix_ms % 1000) * 1_000_000 + rng.integers(-nano_jitter_ns, nano_jitter_ns + 1, n)
    week, itow = utc_to_gps_ms(unix_ms, leap_seconds)

    # no-fix epochs: nothing but time
    nf = ~fix
    for a in (lat_raw, lon_raw, hmsl_mm, height_mm, vn_mm, ve_mm, vd_mm, gspeed_mm, head_raw):
        a[nf] = 0
    hacc_mm[nf] = 4_294_967_295
    vacc_mm[nf] = 3_750_000_000
    head_acc_raw[nf] = 18_000_000
    sacc_mm[nf] = 20_000
    num_sv[nf] = np.minimum(num_sv[nf], rng.integers(0, 4, int(nf.sum())))
    pdop[nf] = 9999
    tacc_ns[nf] = 1_000_000

    # host time of the start of each epoch's burst
    host_epoch_ns = unix_ms * 1_000_000 + np.rint(
        (host_offset_s + latency_s + rng.exponential(jitter_s, n)) * 1e9).astype(np.int64)
    byte_ns = 10.0 / baud * 1e9

    ubx_chunks, nmea_chunks = [], []
    ubx_rows, nmea_rows = [], []
    for i in range(n):
        d = _dt.datetime.fromtimestamp(unix_ms[i] / 1000.0, _dt.timezone.utc)
        ms = int(unix_ms[i] % 1000)
        has = bool(fix[i])
        pvt = UBXMessage(
            "NAV", "NAV-PVT", GET,
            iTOW=int(itow[i]), year=d.year, month=d.month, day=d.day, hour=d.hour,
            min=d.minute, second=d.second, validDate=1, validTime=1,
            fullyResolved=1 if has else 0, validMag=0, tAcc=int(tacc_ns[i]),
            nano=int(nano_ns[i]), fixType=int(fix_type[i]), gnssFixOk=1 if has else 0,
            diffSoln=0, psmState=0, headVehValid=0, carrSoln=0,
            confirmedAvai=1, confirmedDate=1 if has else 0, confirmedTime=1 if has else 0,
            numSV=int(num_sv[i]), lon=_scaled(int(lon_raw[i]), 1e-7),
            lat=_scaled(int(lat_raw[i]), 1e-7), height=int(height_mm[i]), hMSL=int(hmsl_mm[i]),
            hAcc=int(hacc_mm[i]), vAcc=int(vacc_mm[i]), velN=int(vn_mm[i]), velE=int(ve_mm[i]),
            velD=int(vd_mm[i]), gSpeed=int(gspeed_mm[i]), headMot=_scaled(int(head_raw[i]), 1e-5),
            sAcc=int(sacc_mm[i]), headAcc=_scaled(int(head_acc_raw[i]), 1e-5),
            pDOP=_scaled(int(pdop[i]), 0.01), invalidLlh=0 if has else 1,
            lastCorrectionAge=0, headVeh=0.0, magDec=0.0, magAcc=0.0,
        ).serialize()

        tod = _dt.time(d.hour, d.minute, d.second, ms * 1000)
        date = d.date()
        if has:
            la = lat_raw[i] * 1e-7
            lo = lon_raw[i] * 1e-7
            kn = gspeed_mm[i] / 1000.0 * KNOTS_PER_MPS
            cog = f"{head_raw[i] / 1e5:.2f}"
            sentences = [
                NMEAMessage(talker, "GGA", GET, time=tod, lat=la, lon=lo, quality=1,
                            numSV=int(num_sv[i]), HDOP=f"{hdop[i]:.2f}",
                            alt=f"{hmsl_mm[i] / 1000.0:.1f}", altUnit="M",
                            sep=f"{geoid_sep_m:.1f}", sepUnit="M", diffAge="", diffStation=""),
                NMEAMessage(talker, "RMC", GET, time=tod, status="A", lat=la, lon=lo,
                            spd=f"{kn:.3f}", cog=cog, date=date, mv="", mvEW="",
                            posMode="A", navStatus="V"),
                NMEAMessage(talker, "VTG", GET, cogt=cog, cogtUnit="T", cogm="", cogmUnit="M",
                            sogn=f"{kn:.3f}", sognUnit="N",
                            sogk=f"{gspeed_mm[i] / 1000.0 * 3.6:.3f}", sogkUnit="K",
                            posMode="A"),
            ]
        else:
            ts = tod.strftime("%H%M%S.%f")[:9]
            ds = date.strftime("%d%m%y")
            sentences = [
                NMEAMessage(talker, "GGA", GET, payload=[ts, "", "", "", "", "0",
                                                         f"{int(num_sv[i]):02d}", "99.99",
                                                         "", "", "", "", "", ""]),
                NMEAMessage(talker, "RMC", GET, payload=[ts, "V", "", "", "", "", "", "", ds,
                                                         "", "", "N", "V"]),
                NMEAMessage(talker, "VTG", GET, payload=["", "T", "", "M", "", "N", "", "K", "N"]),
            ]
        nmea_bytes = [s.serialize() for s in sentences]

        sent = len(pvt)
        ubx_chunks.append(pvt)
        ubx_rows.append((host_epoch_ns[i] + int(sent * byte_ns), len(pvt)))
        for s in nmea_bytes:
            sent += len(s)
            nmea_chunks.append(s)
            nmea_rows.append((host_epoch_ns[i] + int(sent * byte_ns), len(s)))

    def _index(rows):
        if not rows:
            return np.zeros((0, 3), np.int64)
        a = np.array(rows, dtype=np.int64)
        tns = _strictly_increasing(a[:, 0])
        off = np.concatenate([[0], np.cumsum(a[:, 1])[:-1]])
        return np.stack([tns, off, a[:, 1]], axis=1)

    ubx_index = _index(ubx_rows)
    nmea_index = _index(nmea_rows)
    lat_enc = lat_raw * 1e-7
    lon_enc = lon_raw * 1e-7
    epochs = {
        "t_utc_s": te, "unix_ms": unix_ms, "gps_week": week, "itow_ms": itow,
        "nano_ns": nano_ns, "fix_type": fix_type, "num_sv": num_sv,
        "true_lat": true_lat, "true_lon": true_lon, "true_alt": true_alt,
        "true_speed_mps": spd, "true_course_deg": crs,
        "lat": lat_enc, "lon": lon_enc, "alt": hmsl_mm / 1000.0, "height": height_mm / 1000.0,
        "err_e_m": err_e, "err_n_m": err_n, "err_u_m": err_u,
        "vel_n": vn_mm / 1000.0, "vel_e": ve_mm / 1000.0, "vel_d": vd_mm / 1000.0,
        "speed_mps": gspeed_mm / 1000.0, "course_deg": head_raw / 1e5,
        "h_acc_m": hacc_mm / 1000.0, "v_acc_m": vacc_mm / 1000.0,
        "host_time_ns": ubx_index[:, 0].copy() if n else np.zeros(0, np.int64),
    }
    config = {"rate_hz": rate_hz, "noise_m": noise_m, "seed": seed,
              "host_offset_s": host_offset_s, "latency_s": latency_s,
              "nofix_epochs": nofix_epochs, "leap_seconds": leap_seconds,
              "geoid_sep_m": geoid_sep_m, "corr_time_s": corr_time_s,
              "noise_vertical_m": s_v, "velocity_noise_mps": velocity_noise_mps,
              "jitter_s": jitter_s, "baud": baud, "talker": talker,
              "nano_jitter_ns": nano_jitter_ns,
              "nmea_messages": ["GGA", "RMC", "VTG"], "ubx_messages": ["NAV-PVT"]}
    return GnssStreams(ubx=b"".join(ubx_chunks), nmea=b"".join(nmea_chunks),
                       ubx_index=ubx_index, nmea_index=nmea_index, epochs=epochs, config=config)


def write_gnss_files(streams: GnssStreams, gnss_dir) -> dict:
    """Write ``gnss.ubx``, ``gnss.nmea`` and their ``.index.csv`` into
    *gnss_dir* (atomically). Returns the paths written."""
    from pathlib import Path
    from ..atomic import atomic_write_bytes
    from ..sensors.host_index import write_byte_index
    d = Path(gnss_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"ubx": d / "gnss.ubx", "nmea": d / "gnss.nmea"}
    atomic_write_bytes(paths["ubx"], streams.ubx)
    write_byte_index(d / "gnss.ubx.index.csv", streams.ubx_index)
    atomic_write_bytes(paths["nmea"], streams.nmea)
    write_byte_index(d / "gnss.nmea.index.csv", streams.nmea_index)
    paths["ubx_index"] = d / "gnss.ubx.index.csv"
    paths["nmea_index"] = d / "gnss.nmea.index.csv"
    return paths
