"""Ouster LiDAR captures: a pcap of UDP lidar packets + the sensor metadata
JSON, read with ouster-sdk (an optional extra: ``pip install ouster-sdk``;
version 1.0.1 tested with numpy 1.24 / Python 3.11).

Each complete or partial scan (LidarFrame) becomes one frame: its frame id,
the first/last valid measurement timestamps (sensor clock, ns), how many
columns were valid, and optionally the XYZ points (metres, sensor frame)
from the SDK's XYZ look-up table.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from .base import ReadReport

PACKAGE = "ouster-sdk"


def _sdk():
    try:
        from ouster.sdk import core, open_source
    except ImportError as err:
        raise UserError(f"Reading Ouster pcap captures needs the optional Python package "
                        f"{PACKAGE} (`pip install -c constraints.txt {PACKAGE}==1.0.1` into the "
                        f"Python that runs QGIS). Per-scan point files (PCD) import without it.") from err
    return core, open_source


def find_metadata(pcap: Path, metadata=None) -> Path:
    if metadata:
        meta = Path(metadata)
        if not meta.is_file():
            raise UserError(f"Ouster metadata {meta} does not exist.")
        return meta
    for cand in (pcap.with_suffix(".json"), pcap.parent / "metadata.json"):
        if cand.is_file():
            return cand
    raise UserError(f"The Ouster pcap {pcap} has no sensor metadata JSON: put it beside the pcap "
                    f"as {pcap.with_suffix('.json').name} (or metadata.json), or pass it as METADATA. "
                    "Without the beam angles and packet format the packets cannot be decoded.")


@dataclass
class OusterScan:
    frame_id: int
    t_first_ns: int          # first valid column's measurement timestamp (sensor clock)
    t_last_ns: int
    valid_columns: int
    complete: bool
    points: int              # returns with range > 0
    xyz: np.ndarray | None = None   # (H, W, 3) metres, sensor frame (when asked)
    range_mm: np.ndarray | None = None
    reflectivity: np.ndarray | None = None


@dataclass
class OusterRead:
    pcap: str
    metadata: str
    product: str
    serial: str
    beams: int
    columns: int
    mode: str
    scans: list = field(default_factory=list)
    report: ReadReport = None


def read_ouster_pcap(pcap, metadata=None, with_points: bool = False, progress=SILENT) -> OusterRead:
    pcap = Path(pcap)
    if not pcap.is_file():
        raise UserError(f"Ouster pcap {pcap} does not exist.")
    meta = find_metadata(pcap, metadata)
    core, open_source = _sdk()
    report = ReadReport(source=str(pcap), kind="ouster")
    try:
        src = open_source(str(pcap), meta=[str(meta)])
    except Exception as err:  # the SDK's own message names the problem
        raise UserError(f"ouster-sdk cannot open {pcap} with {meta.name}: {err}") from err
    try:
        info = src.sensor_info[0]
        lut = core.XYZLut(info) if with_points else None
        out = OusterRead(pcap=str(pcap), metadata=str(meta), product=str(info.prod_line),
                         serial=str(info.sn), beams=int(info.format.pixels_per_column),
                         columns=int(info.format.columns_per_frame),
                         mode=str(info.config.lidar_mode), report=report)
        for n, frames in enumerate(src):
            progress.check()
            scan = frames[0] if frames is not None else None
            if scan is None:
                report.drop("empty frame")
                continue
            ts = np.asarray(scan.timestamp)
            valid = ts > 0
            if not valid.any():
                report.drop("frame without a valid column")
                continue
            rng = np.asarray(scan.field(core.ChanField.RANGE))
            item = OusterScan(frame_id=int(scan.frame_id), t_first_ns=int(ts[valid].min()),
                              t_last_ns=int(ts[valid].max()), valid_columns=int(valid.sum()),
                              complete=bool(scan.complete()), points=int((rng > 0).sum()))
            if not item.complete:
                report.note(f"frame {item.frame_id} is partial ({item.valid_columns}/{out.columns} columns)")
            if with_points:
                item.xyz = np.asarray(lut(rng), dtype=np.float32)
                item.range_mm = rng.astype(np.uint32)
                if scan.has_field(core.ChanField.REFLECTIVITY):
                    item.reflectivity = np.asarray(scan.field(core.ChanField.REFLECTIVITY))
            out.scans.append(item)
    finally:
        try:
            src.close()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass
    if not out.scans:
        raise UserError(f"No LiDAR scan could be decoded from {pcap} with metadata {meta.name} "
                        f"({report.n_dropped} frames dropped): does the metadata belong to this capture?")
    report.records = len(out.scans)
    report.set_span([s.t_first_ns for s in out.scans] + [s.t_last_ns for s in out.scans])
    report.note(f"{out.product} {out.serial}, {out.beams}x{out.columns}, mode {out.mode}; "
                "times are the sensor clock")
    return out
