"""Several sessions as one INPUT: paths separated by semicolons, each a session
GeoPackage, a folder whose session GeoPackages are taken in name order, or a
pattern such as 'folder/*.gpkg' (QGIS's file parameter refuses a bare folder,
so Processing users write the pattern)."""
from __future__ import annotations

import glob
from pathlib import Path

from ..progress import UserError
from ..street2sat.frames import IMAGE_SUFFIXES


def session_paths(value, *, suffix=".gpkg"):
    """The session files that ``value`` names: 'a.gpkg', 'a.gpkg;b.gpkg', 'folder' or 'folder/*.gpkg;c.gpkg'."""
    items = [p.strip() for p in str(value or "").split(";") if p.strip()]
    if not items:
        raise UserError("INPUT is empty: give a session GeoPackage, several separated by ';', or a folder of them.")
    paths, missing = [], []
    for item in items:
        pattern = glob.has_magic(item)
        if pattern or Path(item).is_dir():
            found = sorted(glob.glob(item)) if pattern else sorted(str(p) for p in Path(item).iterdir())
            found = [p for p in found if p.lower().endswith(suffix) and Path(p).is_file()]
            if not found:
                raise UserError(f"{item} holds no session GeoPackage ({suffix}).")
            paths += found
        elif Path(item).is_file():
            paths.append(item)
        else:
            missing.append(item)
    if missing:
        raise UserError(f"INPUT names {len(missing)} file(s) that do not exist: {', '.join(missing)}.")
    return paths


def query_sources(value):
    """localize_images's INPUT: one session or one folder of images, as given; or several sessions (a list)."""
    text = str(value or "").strip()
    folder = Path(text)
    if ";" not in text and not glob.has_magic(text):
        names = [q.suffix.lower() for q in folder.iterdir()] if folder.is_dir() else []
        if not (".gpkg" in names and not IMAGE_SUFFIXES & set(names)):
            return text
    paths = session_paths(text)
    return paths if len(paths) > 1 else paths[0]
