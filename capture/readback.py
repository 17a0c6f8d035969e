"""Reading a captured recording back, checking it, and closing one that a
crash left open (docs/capture.md).

Byte streams are read back whole by ``algorithms.sensors.byte_stream``
(segments joined, index offsets shifted, unindexed tail bytes kept); the same
reader serves import.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..algorithms.progress import UserError
from ..algorithms.sensors.byte_stream import read_byte_stream, stream_segments  # noqa: F401 (re-exported)
from .storage import patch_wav_sizes, write_json_atomic

MANIFEST = "recording.json"


def load_manifest(root) -> dict:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise UserError(f"{root} is not a recording: no {MANIFEST}.")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise UserError(f"{path} is not valid JSON ({err}).") from None


def read_frame_index(root, sensor: str) -> dict:
    """A frame stream's index columns (``frame``, ``host_time_ns``, files),
    dropping a cut last line."""
    path = Path(root) / sensor / "index.csv"
    lines = path.read_text(encoding="utf-8").split("\n")
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:-1] if ln]      # the last piece: after the last newline
    rows = [r for r in rows if len(r) == len(header)]
    cols = {h: [r[i] for r in rows] for i, h in enumerate(header)}
    for h in ("frame", "scan", "host_time_ns", "sensor_time_ns", "frame_id", "packets"):
        if h in cols:
            cols[h] = np.array([int(v) for v in cols[h]], dtype=np.int64)
    return cols


def check_recording(root) -> dict:
    """Per sensor: what is there and whether it is consistent."""
    root = Path(root)
    man = load_manifest(root)
    out = {"status": man.get("capture", {}).get("status"), "sensors": {}}
    sensor_dirs = {p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")}
    for name in sorted(set(man.get("sensors", {})) | sensor_dirs):
        entry = man.get("sensors", {}).get(name, {})
        rep = {"in_manifest": name in man.get("sensors", {}), "driver": entry.get("driver")}
        t = np.zeros(0, np.int64)
        if stream_segments(root, name):
            bs = read_byte_stream(root, name)
            t = bs.host_time_ns
            rep.update(bytes=len(bs.data), rows=int(len(bs.index)), segments=len(bs.segments),
                       unindexed_bytes=bs.unindexed_bytes, problems=bs.problems,
                       monotonic=bool(np.all(np.diff(t) >= 0)))
        if (root / name / "index.csv").is_file():
            cols = read_frame_index(root, name)
            ft = cols.get("host_time_ns", np.zeros(0, np.int64))
            rep.update(frames=int(len(ft)),
                       monotonic=bool(np.all(np.diff(ft) >= 0)) and rep.get("monotonic", True))
            t = t if len(t) else ft
        if len(t):
            rep["t0_ns"], rep["t1_ns"] = int(t[0]), int(t[-1])
        out["sensors"][name] = rep
    return out


def recover(root) -> dict:
    """Close a recording a crash or a power cut left open: WAV sizes set,
    segments missing from the manifest added, status ``recovered``. Device
    bytes are never touched."""
    root = Path(root)
    man = load_manifest(root)
    cap = man.setdefault("capture", {})
    if cap.get("status") not in ("recording", "starting"):
        return {"recovered": False, "status": cap.get("status")}
    sensors = man.setdefault("sensors", {})
    for p in root.iterdir():
        if not p.is_dir() or p.name.startswith("."):
            continue
        name = p.name
        segs = stream_segments(root, name)
        for seg in segs:
            if seg.suffix == ".wav":
                try:
                    patch_wav_sizes(seg)
                except ValueError:
                    pass
        if not segs:
            continue
        entry = sensors.setdefault(name, {})
        meta = [f"{name}/metadata.json"] if (p / "metadata.json").exists() else []
        entry["files"] = meta + [str(s.relative_to(root)) for s in segs]
        bs = read_byte_stream(root, name)
        entry["recovered"] = {"bytes": len(bs.data), "rows": int(len(bs.index)),
                              "unindexed_bytes": bs.unindexed_bytes,
                              "last_host_time_ns": int(bs.index[-1, 0]) if len(bs.index) else None}
    was = cap.get("status")
    cap["status"] = "recovered"
    cap["recovered_from"] = was
    write_json_atomic(root / MANIFEST, man)
    return {"recovered": True, "was": was}
