"""Seeded mutation fuzzing of every reader (``make fuzz``; a slice runs in
``make test`` through tests/test_fuzz_slice.py).

Each reader gets seed inputs (the real device samples in shared/data/real and
small well-formed files built here) and a fixed number of mutated copies:
truncated, bytes flipped, garbage or repeated chunks inserted, lines shuffled,
duplicated or cut, CSV fields broken. Every case must end in data or in the
project's own ``UserError``; any other exception, a case slower than the
hang limit, an emitted position off the Earth or a time going backwards is a
failure. Prints the counts per reader; exit status 1 on any failure.

    python scripts/fuzz.py [--cases 500] [--seed 17] [--reader ubx ...]
"""
from __future__ import annotations

import argparse
import os
import random
import shutil
import struct
import sys
import tempfile
import time
import traceback
import wave
from collections import Counter
from datetime import datetime, timedelta, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests import conftest  # noqa: E402,F401  (makes the checkout importable as street2gis)

import numpy as np  # noqa: E402

from street2gis.algorithms.progress import UserError  # noqa: E402

SHARED_DATA = conftest.SHARED_DATA
HANG_S = 10.0
NS = 1_000_000_000
T0 = datetime(2024, 9, 22, 11, 0, 0, tzinfo=timezone.utc)


# ------------------------------------------------------------------ well-formed samples
def ubx_checksum(body: bytes) -> bytes:
    a = b = 0
    for byte in body:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return bytes((a, b))


def ubx_message(cls_id: bytes, payload: bytes) -> bytes:
    body = cls_id + struct.pack("<H", len(payload)) + payload
    return b"\xb5\x62" + body + ubx_checksum(body)


def nav_pvt(t: datetime, lat: float, lon: float, fix_type=3, speed_mm_s=1200, head_deg=45.0) -> bytes:
    itow = int(((t.weekday() + 1) % 7 * 86400 + t.hour * 3600 + t.minute * 60 + t.second) * 1000)
    payload = struct.pack("<IHBBBBBBIiBBBBiiiiIIiiiiiIIHH4xihH", itow, t.year, t.month, t.day, t.hour,
                          t.minute, t.second, 0x07, 20, t.microsecond * 1000, fix_type, 0x01, 0, 12,
                          int(round(lon * 1e7)), int(round(lat * 1e7)), 45000, 25000, 1500, 2500,
                          800, 800, 0, speed_mm_s, int(head_deg * 1e5), 300, 500000, 120, 0, 0, 0, 0)
    return ubx_message(b"\x01\x07", payload)


def walk(n, lat0=58.3859, lon0=26.7252, step_m=1.2):
    """n positions of a straight walk north-east, one per second."""
    k = np.arange(n)
    lat = lat0 + k * step_m * 0.7 / 111_320.0
    lon = lon0 + k * step_m * 0.7 / (111_320.0 * np.cos(np.radians(lat0)))
    return [(T0 + timedelta(seconds=int(i)), float(la), float(lo)) for i, la, lo in zip(k, lat, lon)]


def ubx_log(n=60) -> bytes:
    return b"".join(nav_pvt(t, la, lo) for t, la, lo in walk(n))


def nmea_sentence(body: str) -> bytes:
    check = 0
    for ch in body.encode("ascii"):
        check ^= ch
    return f"${body}*{check:02X}\r\n".encode("ascii")


def _ddmm(value, width):
    deg = int(abs(value))
    return f"{deg:0{width}d}{(abs(value) - deg) * 60:07.4f}"


def nmea_epoch(t: datetime, lat: float, lon: float) -> bytes:
    hms = t.strftime("%H%M%S") + ".00"
    ns, ew = ("N" if lat >= 0 else "S"), ("E" if lon >= 0 else "W")
    la, lo = _ddmm(lat, 2), _ddmm(lon, 3)
    return (nmea_sentence(f"GPGGA,{hms},{la},{ns},{lo},{ew},1,09,0.9,45.0,M,18.0,M,,")
            + nmea_sentence(f"GPRMC,{hms},A,{la},{ns},{lo},{ew},2.3,45.0,{t.strftime('%d%m%y')},,,A"))


def nmea_log(n=60) -> bytes:
    return b"".join(nmea_epoch(t, la, lo) for t, la, lo in walk(n))


def gpx_text(points) -> str:
    pts = "".join(f'<trkpt lat="{la}" lon="{lo}"><ele>40</ele><time>{t}</time></trkpt>\n'
                  for t, la, lo in points)
    return ('<?xml version="1.0"?>\n<gpx version="1.1" creator="fuzz" xmlns="http://www.topografix.com/GPX/1/1">'
            f"<trk><trkseg>\n{pts}</trkseg></trk></gpx>\n")


def gpx_log(n=40) -> str:
    return gpx_text([(t.strftime("%Y-%m-%dT%H:%M:%SZ"), la, lo) for t, la, lo in walk(n)])


def datapoints_csv(n=80) -> str:
    lines = ["System Timestamp,GPS Timestamp,Latitude,Longitude,Heading Angle,filename"]
    for i, (t, la, lo) in enumerate(walk(n)):
        system = 91.1 + i          # mm:ss.s of a clock that started 01:31.1
        lines.append(f"{int(system // 60) % 60:02d}:{system % 60:04.1f},{t.strftime('%d/%m/%Y %H:%M')},"
                     f"{la:.7f},{lo:.7f},45.0,{53 + 24 * i:04d}")
    return "\n".join(lines) + "\n"


def witmotion_stream(n=200) -> bytes:
    from street2gis.algorithms.sensors import witmotion
    t = np.arange(n) / 100.0
    return witmotion.encode_packets(device_time_s=1.7e9 + t, accel_g=np.tile([0.0, 0.0, 1.0], (n, 1)),
                                    gyro_dps=np.zeros((n, 3)), angle_deg=np.zeros((n, 3)))


def wav_bytes(seconds=0.2, rate=8000) -> bytes:
    import io
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        tone = (np.sin(np.arange(int(seconds * rate)) * 0.3) * 8000).astype("<i2")
        w.writeframes(tone.tobytes())
    return buf.getvalue()


def pcd_bytes(beams=4, columns=16) -> bytes:
    import io
    from street2gis.algorithms.sensors.pointcloud import scan_to_pointcloud
    from pypcd4 import Encoding as encoding
    xyz = np.random.default_rng(1).normal(size=(beams, columns, 3)).astype(np.float32)
    pc = scan_to_pointcloud(xyz, np.full((beams, columns), 5000), np.full((beams, columns), 10))
    buf = io.BytesIO()
    pc.save(buf, encoding=encoding.BINARY)
    return buf.getvalue()


def png_bytes(value=128) -> bytes:
    import cv2
    ok, data = cv2.imencode(".png", np.full((16, 16, 3), value, np.uint8))
    return data.tobytes()


def recording_folder(root: Path, n_frames=6, n_epochs=12) -> Path:
    """A minimal recording folder (contract 1): GNSS as UBX with its host index,
    a stereo index with its images, the manifest."""
    import json
    from street2gis.algorithms.sensors import host_index
    root.mkdir(parents=True, exist_ok=True)
    (root / "gnss").mkdir(exist_ok=True)
    msgs = [nav_pvt(t, la, lo) for t, la, lo in walk(n_epochs)]
    (root / "gnss" / "gnss.ubx").write_bytes(b"".join(msgs))
    host0 = int(T0.timestamp() * NS) + NS // 10
    host_index.write_byte_index(root / "gnss" / "gnss.ubx.index.csv", host_index.byte_index_from_chunks(
        [host0 + i * NS for i in range(n_epochs)], [len(m) for m in msgs]))
    (root / "stereo").mkdir(exist_ok=True)
    rows = []
    for i in range(n_frames):
        left, right = f"left/{i:06d}.png", f"right/{i:06d}.png"
        for name in (left, right):
            (root / "stereo" / name).parent.mkdir(exist_ok=True)
            (root / "stereo" / name).write_bytes(png_bytes(60 + 10 * i))
        rows.append((i, host0 + NS // 2 + i * NS, left, right))
    host_index.write_csv(root / "stereo" / "index.csv", ("frame", "host_time_ns", "left", "right"), rows)
    manifest = {"format": "street2gis-recording", "format_version": 1,
                "sensors": {"gnss": {"files": ["gnss/gnss.ubx"]}, "stereo": {"files": ["stereo/index.csv"]}}}
    (root / "recording.json").write_text(json.dumps(manifest))
    return root


# ------------------------------------------------------------------ mutations
def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(8)
        n = len(b)
        if n == 0:
            b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
            continue
        at = rng.randrange(n)
        if op == 0:                                   # truncate
            del b[rng.randrange(n):]
        elif op == 1:                                 # flip bits
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif op == 2:                                 # insert garbage
            b[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        elif op == 3:                                 # delete a chunk
            del b[at:at + rng.randint(1, 64)]
        elif op == 4:                                 # repeat a chunk elsewhere (replayed/out-of-order data)
            chunk = b[at:at + rng.randint(1, 200)]
            where = rng.randrange(len(b) + 1)
            b[where:where] = chunk
        elif op == 5:                                 # a field set to an extreme value
            b[at:at + 4] = rng.choice([b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"\x7f\xff\xff\xff",
                                       b"\x80\x00\x00\x00"])
        elif op == 6:                                 # a framing header with a lying length
            b[at:at] = rng.choice([b"\xb5\x62\x01\x07\xff\xff", b"\xb5\x62\x01\x07\x5c\x00", b"$GPGGA,",
                                   b"\x55\x51", b"\x55"])
        else:                                         # swap two chunks
            j = rng.randrange(n)
            k = rng.randint(1, 40)
            b[at:at + k], b[j:j + k] = b[j:j + k], b[at:at + k]
    return bytes(b)


def mutate_text(text: str, rng: random.Random) -> str:
    lines = text.split("\n")
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(9)
        if not lines:
            break
        i = rng.randrange(len(lines))
        if op == 0:
            lines.insert(rng.randrange(len(lines) + 1), lines[i])              # duplicated line
        elif op == 1:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]                          # out of order
        elif op == 2:
            del lines[i]
        elif op == 3:
            lines[i] = lines[i][: rng.randrange(len(lines[i]) + 1)]          # cut line
        elif op == 4:
            fields = lines[i].split(",")
            k = rng.randrange(len(fields))
            fields[k] = rng.choice(["", "nan", "inf", "-1", "95.5", "226.7", "9" * 25, "x", "2525",
                                    "31/13/2024 25:61", "99:99.9", "-0", "1e308", "\x00"])
            lines[i] = ",".join(fields)
        elif op == 5:
            lines.reverse()
        elif op == 6:
            lines[i] = lines[i].replace(rng.choice("0123456789"), rng.choice("0123456789"))
        elif op == 7:
            s = lines[i]
            k = rng.randrange(len(s) + 1)
            lines[i] = s[:k] + rng.choice(['"', "<", ">", "&", "é", "\ufeff", ",", ";", "\t"]) + s[k:]
        else:
            fields = lines[i].split(",")
            if len(fields) > 1:
                del fields[rng.randrange(len(fields))]                      # missing column
                lines[i] = ",".join(fields)
    return "\n".join(lines)


# ------------------------------------------------------------------ checks of what a reader emits
class Bad(Exception):
    """A reader emitted something it must not."""


def check_positions(lat, lon, valid=None, what="position"):
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    if valid is not None:
        lat, lon = lat[np.asarray(valid, bool)], lon[np.asarray(valid, bool)]
    off = np.isfinite(lat) & ~((np.abs(lat) <= 90) & (np.abs(lon) <= 180))
    if off.any() or (np.isfinite(lat) != np.isfinite(lon)).any():
        raise Bad(f"{what} off the Earth: {lat[off][:3]}, {lon[off][:3]}")


def check_forward(times, what="time"):
    t = np.asarray(times, np.int64)
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise Bad(f"{what} goes backwards")


def check_track(track):
    v = np.asarray(track.valid, bool)
    check_positions(track.lat, track.lon, v)
    check_forward(track.utc_ns[v], "UTC")
    check_forward(track.host_time_ns[v], "host time")


# ------------------------------------------------------------------ one target per reader
class Target:
    """A reader, its seed inputs and how one case is written and run."""
    name = ""
    binary = True
    suffix = ""

    def seeds(self) -> list:
        raise NotImplementedError

    def run(self, path: Path):
        raise NotImplementedError

    def case(self, seed, rng, folder: Path) -> Path:
        path = folder / f"case{self.suffix}"
        if self.binary:
            path.write_bytes(mutate_bytes(seed, rng))
        else:
            path.write_text(mutate_text(seed, rng), encoding="utf-8", errors="surrogateescape")
        return path


def _real(*names):
    if SHARED_DATA is None:
        return []
    return [(SHARED_DATA / n).read_bytes() for n in names if (SHARED_DATA / n).is_file()]


class Ubx(Target):
    name, suffix = "ubx", ".ubx"

    def seeds(self):
        return _real("gnss/ubx-pygpsdata-NAV.log", "gnss/ubx-pygpsdata-MIXED2.log",
                     "gnss/ubx-pygpsdata-HNR.log", "gnss/ubx-pygpsdata-BADCK2.log") + [ubx_log()]

    def run(self, path):
        from street2gis.algorithms.io.gnss import read_gnss
        check_track(read_gnss(path).track)


class Nmea(Ubx):
    name, suffix = "nmea", ".nmea"

    def seeds(self):
        return _real("gnss/nmea-pygpsdata-nmea4.log", "gnss/nmea-pygpsdata-mixed.log",
                     "gnss/nmea-septentriox5_nmea.log") + [nmea_log()]


class Gpx(Target):
    name, suffix, binary = "gpx", ".gpx", False

    def seeds(self):
        return [s.decode("utf-8") for s in _real("gnss/sf_30km_h.gpx")] + [gpx_log()]

    def run(self, path):
        from street2gis.algorithms.io.gpx import read_gpx
        check_track(read_gpx(path).track)


class Datapoints(Target):
    name, suffix, binary = "datapoints", ".csv", False

    def seeds(self):
        return [datapoints_csv()]

    def run(self, path):
        from street2gis.algorithms.io.datapoints import read_datapoints
        r = read_datapoints(path)
        check_track(r.gnss.track)
        check_forward(np.round(np.asarray(r.system_s) * 10).astype(np.int64), "system time")


class WitMotion(Target):
    name, suffix = "witmotion", ".witmotion"

    def seeds(self):
        return [witmotion_stream()]

    def run(self, path):
        from street2gis.algorithms.io.recording_reader import read_witmotion
        data = path.read_bytes()
        rows = np.array([[1_000 + 10 * i, o, min(64, len(data) - o)] for i, o in enumerate(range(0, len(data), 64))],
                        np.int64).reshape(-1, 3)
        cols, _ = read_witmotion(data, rows if len(rows) else None, source=path)
        if cols is not None:
            check_forward(cols["host_time_ns"], "IMU host time")


class Ouster(Target):
    name, suffix = "ouster", ".pcap"

    def seeds(self):
        return _real("lidar/OS-1-32-G_v2.1.1_1024x10.pcap")

    def case(self, seed, rng, folder):
        path = super().case(seed, rng, folder)
        meta = (SHARED_DATA / "lidar" / "OS-1-32-G_v2.1.1_1024x10.json").read_text()
        # one case in four breaks the metadata JSON instead of the packets
        if rng.random() < 0.25:
            path.write_bytes(seed)
            meta = mutate_text(meta, rng)
        path.with_suffix(".json").write_text(meta, encoding="utf-8", errors="surrogateescape")
        return path

    def run(self, path):
        from street2gis.algorithms.io.ouster import read_ouster_pcap
        r = read_ouster_pcap(path)
        check_forward([s.t_first_ns for s in r.scans if s.complete], "scan time")


class Pcd(Target):
    name, suffix = "pcd", ".pcd"

    def seeds(self):
        return [pcd_bytes()]

    def run(self, path):
        from street2gis.algorithms.sensors.pointcloud import read_scan
        read_scan(path)


class Wav(Target):
    name, suffix = "wav", ".wav"

    def seeds(self):
        return [wav_bytes()]

    def run(self, path):
        from street2gis.algorithms.io.audio import read_wav
        r = read_wav(path)
        if not np.all(np.isfinite(r.samples)):
            raise Bad("non-finite audio samples")


class Exif(Target):
    name, suffix = "exif", ".jpg"

    def seeds(self):
        # the EXIF header of the real photos (the reader stops at the image data)
        return [s[:70_000] for s in _real("images/DSC00001.JPG", "images/DSC00497.JPG")]

    def run(self, path):
        from street2gis.algorithms.io.exif_images import read_image_folder
        r = read_image_folder(path.parent, check_decode=False)
        check_positions([i.lat for i in r.info], [i.lon for i in r.info], what="EXIF position")
        if r.gnss is not None:
            check_track(r.gnss.track)


class IndexCsv(Target):
    """The recording folder's index CSVs (stereo frames, GNSS byte index) and its manifest."""
    name, binary = "index_csv", False

    def seeds(self):
        return ["stereo/index.csv", "gnss/gnss.ubx.index.csv", "recording.json"]

    def case(self, seed, rng, folder):
        root = recording_folder(folder / "rec")
        target = root / seed
        target.write_text(mutate_text(target.read_text(), rng), encoding="utf-8", errors="surrogateescape")
        return root

    def run(self, path):
        from street2gis.algorithms.io.recording_reader import read_recording
        r = read_recording(path)
        if r.trajectory is not None:
            check_positions(r.trajectory["lat"], r.trajectory["lon"])
            check_forward(r.trajectory["host_time_ns"], "trajectory time")
        for name, cols in r.frames.items():
            check_forward(cols["host_time_ns"], f"frames_{name} time")
            check_positions(cols["lat"], cols["lon"], what=f"frames_{name} position")
            for f in cols["file"]:
                if ".." in Path(str(f)).parts or Path(str(f)).is_absolute():
                    raise Bad(f"frame file outside the recording: {f}")


class SessionGpkg(Target):
    name, suffix = "session", ".gpkg"
    _seed = None

    def seeds(self):
        if SessionGpkg._seed is None:
            from street2gis.algorithms.io.recording_reader import import_recording
            work = Path(tempfile.mkdtemp(prefix="fuzz-session-"))
            try:
                import_recording(recording_folder(work / "rec"), work / "session.gpkg")
                SessionGpkg._seed = (work / "session.gpkg").read_bytes()
            finally:
                shutil.rmtree(work, ignore_errors=True)
        return [SessionGpkg._seed]

    def case(self, seed, rng, folder):
        path = folder / "session.gpkg"
        b = bytearray(seed)
        for _ in range(rng.randint(1, 3)):            # a few bytes of a page overwritten, or the file cut
            if rng.random() < 0.1:
                del b[rng.randrange(len(b)):]
                continue
            at = rng.randrange(max(len(b), 1))
            n = rng.randint(1, 64)
            b[at:at + n] = bytes(rng.randrange(256) for _ in range(n))
        path.write_bytes(bytes(b))
        return path

    def run(self, path):
        from street2gis.algorithms import session as S
        S.read_info(path)
        traj = S.read_layer(path, S.TRAJECTORY)
        for s in S.frame_streams(path):
            S.read_layer(path, S.frames_layer(s))
        check_positions(traj["geom_lat"], traj["geom_lon"], what="session trajectory")


TARGETS = [Ubx(), Nmea(), Gpx(), Datapoints(), WitMotion(), Ouster(), Pcd(), Wav(), Exif(), IndexCsv(),
           SessionGpkg()]


# ------------------------------------------------------------------ the loop
def fuzz(targets, cases: int, seed: int, out=print) -> dict:
    """Run ``cases`` mutated inputs per target; return {name: Counter of outcomes}."""
    results = {}
    for target in targets:
        seeds = target.seeds()
        counts = Counter()
        failures = []
        if not seeds:
            out(f"{target.name:>11}: no seed input (shared/data/real missing?): skipped")
            continue
        rng = random.Random(f"{seed}-{target.name}")
        slowest = 0.0
        for k in range(cases):
            folder = Path(tempfile.mkdtemp(prefix=f"fuzz-{target.name}-"))
            try:
                path = target.case(seeds[k % len(seeds)], rng, folder)
                t0 = time.perf_counter()
                try:
                    target.run(path)
                    outcome = "data"
                except UserError:
                    outcome = "user error"
                except Bad as err:
                    outcome = "bad output"
                    failures.append(f"case {k}: {err}")
                except Exception:  # noqa: BLE001 - what fuzzing looks for
                    outcome = "exception"
                    failures.append(f"case {k}: {traceback.format_exc(limit=4)}")
                took = time.perf_counter() - t0
                slowest = max(slowest, took)
                if took > HANG_S:
                    outcome = "hang"
                    failures.append(f"case {k}: {took:.1f} s")
                counts[outcome] += 1
            finally:
                shutil.rmtree(folder, ignore_errors=True)
        counts["slowest_ms"] = int(slowest * 1000)
        results[target.name] = counts
        out(f"{target.name:>11}: {cases} cases: {counts['data']} read, {counts['user error']} refused "
            f"with a clear error, {counts['exception']} other exceptions, {counts['hang']} hangs, "
            f"{counts['bad output']} bad outputs (off the Earth / time backwards); slowest {slowest * 1000:.0f} ms")
        for f in failures[:5]:
            out("    " + f.replace("\n", "\n    "))
    return results


def failed(results: dict) -> int:
    return sum(c["exception"] + c["hang"] + c["bad output"] for c in results.values())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=500)
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("--reader", action="append", choices=[t.name for t in TARGETS])
    args = parser.parse_args(argv)
    targets = [t for t in TARGETS if not args.reader or t.name in args.reader]
    results = fuzz(targets, args.cases, args.seed)
    n_bad = failed(results)
    total = sum(sum(v for k, v in c.items() if k != "slowest_ms") for c in results.values())
    print(f"fuzz: {total} cases over {len(results)} readers, {n_bad} failures")
    return 1 if n_bad else 0


if __name__ == "__main__":
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    sys.exit(main())
