"""Several sessions as one INPUT: paths separated by semicolons, or a folder
whose session GeoPackages are taken in name order."""
from __future__ import annotations

from pathlib import Path

from ..progress import UserError


def session_paths(value, *, suffix=".gpkg"):
    """The session files that ``value`` names (one path, 'a.gpkg;b.gpkg', or a folder)."""
    text = str(value or "").strip()
    if not text:
        raise UserError("INPUT is empty: give a session GeoPackage, several separated by ';', or a folder of them.")
    if ";" not in text and Path(text).is_dir():
        paths = sorted(p for p in Path(text).iterdir() if p.suffix.lower() == suffix)
        if not paths:
            raise UserError(f"The folder {text} holds no session GeoPackage ({suffix}).")
        return [str(p) for p in paths]
    paths = [p.strip() for p in text.split(";") if p.strip()]
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        raise UserError(f"INPUT names {len(missing)} file(s) that do not exist: {', '.join(missing)}.")
    return paths
