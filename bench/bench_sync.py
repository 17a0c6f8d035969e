"""Sync and import figures (issue 3): association at DELTA scale against
scipy's cKDTree, UBX import throughput against a bare pyubx2 read loop, and
the audio lag of a 25-minute 48 kHz track. Every baseline runs in the same
process on the same data."""
import io
import time

import numpy as np

NS = 1_000_000_000
# the thesis's 3.75 km ride (METHOD.md §1) plus an IMU at 200 Hz-ish
DELTA = {"stereo": (91_411, 15.0), "lidar": (15_497, 10.0), "camera": (45_957, 7.5),
         "gnss": (1_598, 1.0), "imu": (300_000, 49.0)}


def delta_scale_times(seed=0):
    """Jittered host timestamps (ns) at the DELTA counts and rates."""
    rng = np.random.default_rng(seed)
    t0 = 1_726_995_600 * NS
    out = {}
    for name, (n, hz) in DELTA.items():
        t = t0 + np.round((np.arange(n) / hz + rng.uniform(0, 0.5 / hz, n)) * NS).astype(np.int64)
        out[name] = t
    ref = out.pop("stereo")
    return ref, out


def time_association(ref, streams, repeat=3):
    """Best-of-``repeat`` seconds for associating every stream: ours
    (searchsorted) and cKDTree (tree build + query), same data."""
    from scipy.spatial import cKDTree

    from street2gis.algorithms.sync import associate
    ours = tree = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for s in streams.values():
            associate(ref, s, 50.0)
        ours = min(ours, time.perf_counter() - t)
        t = time.perf_counter()
        rf = (ref - ref[0]).astype(np.float64)[:, None] / NS
        for s in streams.values():
            kd = cKDTree((s - ref[0]).astype(np.float64)[:, None] / NS)
            kd.query(rf)
        tree = min(tree, time.perf_counter() - t)
    return ours, tree


def long_audio(minutes=25, rate=48000, cam_rate=44100, lag=3.21, seed=2):
    rng = np.random.default_rng(seed)
    dur = minutes * 60.0
    n = int(dur * rate)
    x = (0.02 * rng.standard_normal(n)).astype(np.float32)
    ev = rng.uniform(0, dur - 1, int(minutes * 8))
    for te in ev:
        i = int(te * rate)
        k = np.arange(int(0.2 * rate))
        x[i:i + k.size] += (np.sin(2 * np.pi * rng.uniform(300, 2000) * k / rate) * np.exp(-k / rate * 10)).astype(np.float32)
    # the camera track: same sound, resampled, starting `lag` s later
    from scipy.signal import resample_poly
    start = int(lag * rate)
    y = resample_poly(x[start:start + int((dur - 5) * rate)], 147, 160).astype(np.float32)
    y += (0.02 * rng.standard_normal(y.size)).astype(np.float32)
    return x, y, lag


def _ubx_stream(epochs=20000):
    """A NAV-PVT-per-epoch stream like the simulated receiver's, plus the real
    NAV epoch (all NAV messages) every 10th epoch."""
    import pyubx2
    msgs = []
    for i in range(epochs):
        msgs.append(pyubx2.UBXMessage("NAV", "NAV-PVT", pyubx2.GET, iTOW=i * 100, year=2024, month=9, day=22,
                                      hour=11 + i // 36000, min=(i // 600) % 60, second=(i // 10) % 60,
                                      nano=(i % 10) * 100_000_000, validDate=1,
                                      validTime=1, fixType=3, gnssFixOk=1, lat=58.38 + i * 1e-7,
                                      lon=26.72, numSV=12, hAcc=1500, gSpeed=1200).serialize())
    return b"".join(msgs)


def ubx_throughput(data, repeat=2):
    import pyubx2

    from street2gis.algorithms.io.gnss import read_gnss
    ours = bare = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        r = read_gnss(data)
        ours = min(ours, time.perf_counter() - t)
        t = time.perf_counter()
        n = 0
        for _, msg in pyubx2.UBXReader(io.BytesIO(data), protfilter=7):
            n += 1
        bare = min(bare, time.perf_counter() - t)
    mb = len(data) / 1e6
    return mb / ours, mb / bare, len(r.track), n


def run():
    from street2gis.algorithms.sync import audio_lag

    from .common import Figure
    ref, streams = delta_scale_times()
    ours, tree = time_association(ref, streams)
    data = _ubx_stream()
    mbs_ours, mbs_bare, fixes, msgs = ubx_throughput(data)
    assert fixes == msgs
    rec, cam, lag = long_audio()
    t = time.perf_counter()
    r = audio_lag(rec, 48000, cam, 44100)
    took = time.perf_counter() - t
    err = abs(r.lag_s - lag) * 48000
    return [
        Figure("association at DELTA scale (91,411 stereo vs 15,497 LiDAR + 45,957 camera + 1,598 GNSS"
               " + 300,000 IMU)", ours, "s", "scipy cKDTree build + query", tree,
               ">= 10x faster and < 0.1 s"),
        Figure(f"UBX import of {len(data) / 1e6:.1f} MB NAV-PVT to fix arrays", mbs_ours, "MB/s",
               "bare pyubx2 read loop", mbs_bare, lower_is_better=False),
        Figure(f"audio lag, 25 min at 48 kHz vs 44.1 kHz (error {err:.2f} samples)", took, "s",
               target="< 2 s"),
    ]


if __name__ == "__main__":
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / ".build" / "pkg"))
    sys.path.insert(0, str(root))
    for line in run():
        print(line)
