"""Atomic writes: every output is written under a temporary name beside its
final path and renamed onto it only once complete, so a reader (or the user
after a failed or cancelled run) sees either the old file, or none, or the
whole new one. The one place this is done; every writer uses it."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

# Files SQLite (GeoPackage) and GDAL may leave beside a temporary file.
SIDECAR_SUFFIXES = ("-journal", "-wal", "-shm", ".aux.xml", ".ovr")


def _remove_quietly(path):
    for p in [str(path)] + [str(path) + s for s in SIDECAR_SUFFIXES]:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(p)


def _free_name(path, suffix):
    """A new temporary name beside ``path`` (not created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + (path.suffix if suffix is None else suffix),
                               dir=path.parent)
    os.close(fd)
    os.unlink(tmp)  # the writer creates it; some (OGR, GDAL) refuse an existing file
    return Path(tmp)


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path beside ``path`` (not yet created, same extension
    unless ``suffix`` is given) for a writer that needs a file name (GDAL, OGR,
    OpenCV); on success rename it onto ``path``; on any exception, including
    KeyboardInterrupt and cancellation, remove it and its sidecars."""
    path = Path(path)
    tmp = _free_name(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        _remove_quietly(tmp)


def _parts(tmp):
    """The files a writer made from the temporary name: ``<tmp stem>.<ext>``."""
    prefix = tmp.stem + "."
    return [tmp.parent / name for name in os.listdir(tmp.parent) if name.startswith(prefix)]


@contextlib.contextmanager
def atomic_file_set(path, extensions):
    """``atomic_path`` for a format that is several files differing only in
    their extension (an ESRI Shapefile: .shp, .shx, .dbf, .prj, ...): yield a
    temporary path with ``path``'s extension; on success every file the writer
    made beside it replaces its namesake at ``path`` and the old set's other
    ``extensions`` are removed, so the set is never a mix of two runs; on any
    exception all the temporary files are removed."""
    path = Path(path)
    tmp = _free_name(path, None)
    try:
        yield tmp
        made = {p.name[len(tmp.stem):].lower(): p for p in _parts(tmp)}
        for part in made.values():
            os.replace(part, path.with_suffix(part.name[len(tmp.stem):]))
        for ext in extensions:
            if ext.lower() not in made:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path.with_suffix(ext))
    finally:
        for part in _parts(tmp):
            _remove_quietly(part)


@contextlib.contextmanager
def scratch_path(beside, suffix=None):
    """A temporary path beside ``beside`` (not created; its extension unless
    ``suffix`` is given) for intermediate data that is never an output:
    removed with its sidecars when the block ends, whatever happens."""
    tmp = _free_name(beside, suffix)
    try:
        yield tmp
    finally:
        _remove_quietly(tmp)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", **kwargs):
    """An open file object under a temporary name; renamed onto ``path`` once
    closed without error, flushed to disk first."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path, text: str) -> Path:
    with atomic_open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    return Path(path)
