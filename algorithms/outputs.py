"""Checks of where an algorithm writes and of the rasters it reads, made
before any work so that a bad location is one clear message naming the
parameter, the path and what to do, never a traceback halfway through.
The Processing glue calls these in one line per parameter."""
from __future__ import annotations

import os
from pathlib import Path

from .progress import UserError


def check_output_path(path, *, parameter: str = "OUTPUT", folder: bool = False) -> str:
    """``path`` is where ``parameter`` writes (a file, or with ``folder`` a
    folder): refused when it is a folder (a file), when a parent is a file or
    the folder cannot be written; missing parent folders are created. Returns
    the path as a string."""
    if path in (None, ""):
        raise UserError(f"{parameter}: no output location given.")
    path = Path(path)
    if not folder and path.is_dir():
        raise UserError(f"{parameter}: {path} is a folder; give a file name inside it.")
    if folder and path.exists() and not path.is_dir():
        raise UserError(f"{parameter}: {path} is a file; give a folder.")
    parent = path if folder else path.parent
    blocker = next((p for p in [parent, *parent.parents] if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise UserError(f"{parameter}: {blocker} is a file, so {path} cannot be made under it; "
                        "choose another location.")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{parameter}: cannot create the folder {parent} ({err.strerror}); "
                        "choose a location you can write to.") from err
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{parameter}: the folder {parent} is read-only for you; "
                        "choose a location you can write to.")
    if not folder and path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{parameter}: {path} exists and is read-only; remove it or choose another name.")
    return str(path)


def check_input_raster(path, *, parameter: str = "INPUT") -> str:
    """``path`` opens as a raster: a missing file, a file GDAL cannot read
    (truncated, damaged, not a raster) and an empty raster each get their own
    message (a truncated GeoTIFF is not "not found")."""
    path = Path(str(path))
    if not path.exists():
        raise UserError(f"{parameter}: {path} does not exist.")
    if path.is_dir():
        raise UserError(f"{parameter}: {path} is a folder, not a raster file.")
    if not os.access(path, os.R_OK):
        raise UserError(f"{parameter}: {path} exists but is not readable (permissions).")
    from osgeo import gdal
    gdal.PushErrorHandler("CPLQuietErrorHandler")
    try:
        ds = gdal.OpenEx(str(path), gdal.OF_RASTER)
        problem = gdal.GetLastErrorMsg() if ds is None else None
        if ds is not None and ds.RasterCount:
            band = ds.GetRasterBand(1)
            block = band.GetBlockSize()
            gdal.ErrorReset()
            # the last block is where a cut file ends first
            if band.ReadRaster(max(ds.RasterXSize - block[0], 0), max(ds.RasterYSize - block[1], 0),
                               min(block[0], ds.RasterXSize), min(block[1], ds.RasterYSize)) is None:
                problem = gdal.GetLastErrorMsg() or "its pixels cannot be read"
    except RuntimeError as err:       # GDAL with exceptions enabled by another module
        ds, problem = None, str(err)
    finally:
        gdal.PopErrorHandler()
    if problem is not None:
        size = path.stat().st_size
        raise UserError(f"{parameter}: {path} exists ({size} bytes) but is damaged or truncated, or is "
                        f"not a raster GDAL reads ({problem.strip() or 'unknown format'}). Write it again "
                        "or copy it whole.")
    if ds.RasterXSize * ds.RasterYSize == 0 or ds.RasterCount == 0:
        raise UserError(f"{parameter}: {path} is an empty raster (no pixels or no band).")
    ds = None
    return str(path)
