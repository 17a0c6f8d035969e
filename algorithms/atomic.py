"""Atomic writes: every output is written under a temporary name beside its
final path and renamed onto it only once complete, so a reader (or the user
after a failed or cancelled run) sees either the old file, or none, or the
whole new one. The one place this is done; every writer uses it.

A kill (SIGKILL, power loss) runs no cleanup, so every temporary name
carries the id of the process that made it: ``.<stem>.tmp-<pid>-<token><ext>``
(and ``.<prefix>-<pid>-<token>`` for scratch folders). The first temporary
name a process makes in a folder sweeps that folder of the temporary files
whose process is gone (``sweep_stale``). ``cancel_on_signals`` turns SIGTERM
and SIGINT into the project's ``Cancelled``, so the cleanup runs."""
from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import signal
import threading
from pathlib import Path

from .progress import Cancelled, Progress

# Files SQLite (GeoPackage) and GDAL may leave beside a temporary file.
SIDECAR_SUFFIXES = ("-journal", "-wal", "-shm", ".aux.xml", ".ovr")


def _remove_quietly(path):
    """Remove a temporary file and its sidecars; a failure to remove one (a
    read-only folder) never masks the error that ended the write, and a
    file left behind is swept by a later run once this process is gone."""
    for p in [str(path)] + [str(path) + s for s in SIDECAR_SUFFIXES]:
        with contextlib.suppress(OSError):
            os.unlink(p)


# a temporary file (with any sidecar) or scratch folder, and the process that made it
STALE_RE = re.compile(r"^\.(?:.+\.tmp|street2gis-[a-z]+)-(?P<pid>\d+)-[0-9a-f]{8}")
_swept = set()                 # folders this process has swept


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:     # another user's live process
        return True
    except OverflowError:
        return False
    return True


def sweep_stale(folder) -> int:
    """Remove the temporary files and scratch folders in ``folder`` whose
    process is gone (a kill left them). Returns how many entries went."""
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for e in entries:
        m = STALE_RE.match(e.name)
        if not m or int(m["pid"]) == os.getpid() or _process_alive(int(m["pid"])):
            continue
        with contextlib.suppress(OSError):
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)
            else:
                os.unlink(e.path)
            removed += 1
    return removed


def _sweep_once(folder: Path) -> None:
    key = str(Path(folder).resolve())
    if key not in _swept:
        _swept.add(key)
        sweep_stale(folder)


def _token() -> str:
    return f"{os.getpid()}-{secrets.token_hex(4)}"


def _free_name(path, suffix):
    """A new temporary name beside ``path`` (not created), carrying this
    process's id; the folder's stale temporary files are swept first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _sweep_once(path.parent)
    ext = path.suffix if suffix is None else suffix
    while True:
        tmp = path.parent / f".{path.stem}.tmp-{_token()}{ext}"
        try:   # reserve the name, then free it: some writers (OGR, GDAL) refuse an existing file
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            continue
        os.unlink(tmp)
        return tmp


def scratch_prefix(folder, prefix: str = "street2gis-work") -> str:
    """A name prefix ``.<prefix>-<pid>-<token>`` for a scratch file a library
    makes itself (``tempfile.NamedTemporaryFile(prefix=..., dir=folder)``), so
    that a later run sweeps it after a kill; ``folder`` is swept first."""
    _sweep_once(Path(folder))
    return f".{prefix}-{_token()}"


def new_scratch_dir(folder, prefix: str = "street2gis-work") -> Path:
    """Create a hidden scratch folder ``.<prefix>-<pid>-<token>`` inside
    ``folder`` (the caller removes it; a kill leaves it to the sweep); stale
    ones of dead processes are swept first. ``prefix``: ``street2gis-`` and
    lowercase letters."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _sweep_once(folder)
    path = folder / f".{prefix}-{_token()}"
    path.mkdir()
    return path


@contextlib.contextmanager
def scratch_dir(folder, prefix: str = "street2gis-work"):
    """``new_scratch_dir``, removed whatever happens when the block ends."""
    path = new_scratch_dir(folder, prefix)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def cancel_on_signals(progress: Progress | None = None, signals=(signal.SIGTERM, signal.SIGINT)):
    """Within the block, SIGTERM and SIGINT act as a cancel: the first one
    raises ``Cancelled`` (so every ``finally`` removes its temporary files),
    and the yielded Progress (``progress`` wrapped) reports cancelled from
    then on, which stops GDAL loops through their progress callbacks. Only
    the main thread receives signals; elsewhere (desktop QGIS runs algorithms
    in a task thread, cancelled by its own button) this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield progress
        return
    received = []

    def handler(signum, _frame):
        first = not received
        received.append(signum)
        if first:     # later ones only keep the flag: the cleanup under way finishes
            raise Cancelled(f"stopped by {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        if progress is None:
            yield None
        else:
            yield Progress(progress, lambda: bool(received) or progress.cancelled(), progress.log)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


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
