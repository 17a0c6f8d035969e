"""Organised LiDAR scans as PCL binary PCD files, through ``pypcd4``.

One file per scan (``lidar/scans/NNNNNN.pcd``, ``calibration/lidar.pcd``)::

    FIELDS x y z range reflectivity ring column
    SIZE   4 4 4 4     2            2    2
    TYPE   F F F U     U            U    U
    WIDTH  <columns>   HEIGHT <beams>   DATA binary

* ``x, y, z`` float32 metres in the sensor frame (Ouster convention: X
  forward, Y left, Z up, origin at the sensor's optical centre);
* ``range`` uint32 millimetres along the beam, 0 = no return;
* ``reflectivity`` uint16 (Ouster calibrated reflectivity, 0..255 used);
* ``ring`` uint16 beam index, 0 = top (highest elevation) beam, and
  ``column`` uint16 measurement column, 0 = first azimuth of the scan.

Points are stored row-major as PCL does for organised clouds: row = beam
(``HEIGHT`` rows), column = azimuth (``WIDTH`` columns), so point
``ring * columns + column``. A pixel with no return has ``range == 0`` and
``x = y = z = NaN`` (PCL's invalid point).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..atomic import atomic_open
from ..progress import UserError

PCD_FIELDS = ("x", "y", "z", "range", "reflectivity", "ring", "column")
PCD_TYPES = (np.float32, np.float32, np.float32, np.uint32, np.uint16, np.uint16, np.uint16)


def _pypcd4():
    try:
        from pypcd4 import PointCloud, Encoding
    except ImportError as err:  # pragma: no cover - dependency message
        raise ImportError("Reading/writing PCD scans needs the 'pypcd4' package "
                          "(pip install pypcd4)") from err
    return PointCloud, Encoding


def scan_to_pointcloud(xyz, range_mm, reflectivity, nan_no_return: bool = True):
    """Build the pypcd4 ``PointCloud`` of one organised scan.

    *xyz* (beams, columns, 3) metres, *range_mm* and *reflectivity*
    (beams, columns). With *nan_no_return* the xyz of pixels with range 0 are
    written as NaN.
    """
    PointCloud, Encoding = _pypcd4()
    xyz = np.asarray(xyz, dtype=np.float32)
    rng = np.asarray(range_mm)
    refl = np.asarray(reflectivity)
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"xyz must be (beams, columns, 3), got {xyz.shape}")
    beams, cols = xyz.shape[:2]
    if rng.shape != (beams, cols) or refl.shape != (beams, cols):
        raise ValueError("range_mm and reflectivity must be (beams, columns) like xyz")
    if np.any(rng < 0) or np.any(rng > np.iinfo(np.uint32).max):
        raise ValueError("range_mm out of uint32 range")
    if np.any(refl < 0) or np.any(refl > 65535):
        raise ValueError("reflectivity out of uint16 range")
    if beams > 65535 or cols > 65535:
        raise ValueError("too many beams or columns for uint16 ring/column")
    rng = rng.astype(np.uint32)
    if nan_no_return:
        xyz = xyz.copy()
        xyz[rng == 0] = np.nan
    ring, column = np.meshgrid(np.arange(beams, dtype=np.uint16),
                               np.arange(cols, dtype=np.uint16), indexing="ij")
    arrays = [xyz[..., 0].ravel(), xyz[..., 1].ravel(), xyz[..., 2].ravel(),
              rng.ravel(), refl.astype(np.uint16).ravel(), ring.ravel(), column.ravel()]
    pc = PointCloud.from_points(arrays, PCD_FIELDS, PCD_TYPES)
    # organised: WIDTH = columns, HEIGHT = beams (from_points writes HEIGHT 1)
    pc.metadata = pc.metadata.derive(width=cols, height=beams)
    return pc


def write_scan(path, xyz, range_mm, reflectivity, nan_no_return: bool = True) -> Path:
    """Write one organised scan as a binary PCD file, atomically (temporary
    name + rename). Returns the path."""
    _, Encoding = _pypcd4()
    pc = scan_to_pointcloud(xyz, range_mm, reflectivity, nan_no_return)
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        pc.save(fh, encoding=Encoding.BINARY)
    return path


def read_scan(path) -> dict[str, np.ndarray]:
    """Read an organised PCD scan: ``{"xyz": (beams, columns, 3) float32,
    "range": uint32 mm, "reflectivity": uint16, "ring": uint16,
    "column": uint16}``, each (beams, columns). Files written by other tools
    are read too as long as they carry x, y, z; missing fields are absent
    from the result. An unorganised file (HEIGHT 1) comes back as
    (1, points)."""
    PointCloud, _ = _pypcd4()
    try:
        pc = PointCloud.from_path(str(path))
    except (ValueError, KeyError, IndexError, TypeError, struct.error, OSError) as err:
        # pypcd4 on a cut or damaged file: header or buffer errors of its own
        raise UserError(f"{path} is not a readable PCD point cloud ({type(err).__name__}: {err}).") from err
    md = pc.metadata
    h, w = int(md.height), int(md.width)
    if h * w != int(md.points):
        raise UserError(f"{path}: WIDTH*HEIGHT = {w}*{h} != POINTS {md.points}: a damaged PCD header.")
    data = pc.pc_data
    if len(data) != h * w:
        raise UserError(f"{path}: the header says {h * w} points, the file holds {len(data)}: "
                        "a cut or damaged PCD file.")
    names = data.dtype.names or ()
    for f in ("x", "y", "z"):
        if f not in names:
            raise UserError(f"{path}: PCD file has no '{f}' field")
    out = {"xyz": np.stack([np.asarray(data[f], dtype=np.float32).reshape(h, w)
                            for f in ("x", "y", "z")], axis=-1)}
    for f in ("range", "reflectivity", "ring", "column"):
        if f in names:
            out[f] = np.asarray(data[f]).reshape(h, w).copy()
    return out
