"""Crash-safe writers of the recording folder (docs/recording-format.md,
docs/capture.md).

Rules that make a recording survive a crash, a kill or a full disk:

* Received bytes go to the file at once with ``os.write`` (no user-space
  buffer): a killed recorder loses only what it had not yet read.
* A stream's host-time index row is written right after its bytes, as one
  complete line per ``os.write``, so the index is always a valid prefix
  (at most the very last chunk is unindexed; ``readback`` recovers it).
* ``sync()`` (the recorder calls it at least once a second) fsyncs the open
  files and closes rotated ones after fsyncing them.
* Streams rotate into segments ``NAME.NNNN.EXT`` (each a complete file with
  its own index whose offsets start at 0); the recorder rewrites the
  manifest atomically after every rotation, so it always describes fsynced,
  closed segments plus the open one.
* A disk that fills up raises :class:`DiskFull`; a small reserve file is
  kept so that the final index rows and the manifest can still be written
  after it is released.
"""
from __future__ import annotations

import errno
import io
import json
import os
import struct
import threading
import wave
from pathlib import Path

from ..algorithms.atomic import atomic_write_bytes
from ..algorithms.sensors import host_index

INDEX_HEADER = (",".join(host_index.BYTE_INDEX_FIELDS) + "\n").encode("ascii")

# Test hook (fault injection): called as hook(path, nbytes) before every write
# of stream data; it may raise OSError(ENOSPC) to simulate a full disk.
_fault_hook = None


def set_fault_hook(fn) -> None:
    global _fault_hook
    _fault_hook = fn


class DiskFull(OSError):
    """The disk (or quota) is full: the recording must stop."""

    def __init__(self, path, written=0):
        super().__init__(errno.ENOSPC, f"no space left on the device writing {path}")
        self.path = str(path)
        self.written = written


def _write_all(fd: int, data, path) -> int:
    """Write all of *data*; on ENOSPC raise DiskFull with the bytes written."""
    view = memoryview(data)
    done = 0
    try:
        if _fault_hook is not None:
            _fault_hook(path, len(view))
        while done < len(view):
            done += os.write(fd, view[done:])
    except OSError as err:
        if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise DiskFull(path, done) from err
        raise
    return done


def _open_new(path: Path) -> int:
    path.parent.mkdir(parents=True, exist_ok=True)
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)


def fsync_dir(path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_close(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        try:
            os.close(fd)
        except OSError:
            pass


def write_json_atomic(path, obj) -> None:
    """Manifest write: temporary file + fsync + rename + directory fsync."""
    path = Path(path)
    atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode("utf-8"))
    try:
        os.chmod(path, 0o644)    # the temporary file was private
    except OSError:
        pass
    fsync_dir(path.parent)


def segment_name(stem: str, seq: int, ext: str) -> str:
    return f"{stem}.{seq:04d}{ext}"


class _Segment:
    def __init__(self, rel_file, rel_index, t0_ns):
        self.file = rel_file
        self.index = rel_index
        self.bytes = 0
        self.rows = 0
        self.t0_ns = t0_ns
        self.t1_ns = t0_ns
        self.closed = False

    def as_dict(self):
        d = {"file": self.file, "bytes": self.bytes, "t0_ns": self.t0_ns,
             "t1_ns": self.t1_ns, "closed": self.closed}
        if self.index:
            d["index"] = self.index
            d["rows"] = self.rows
        return d


class ByteStreamWriter:
    """A byte stream (UBX/NMEA, WitMotion, pcap) in rotating segments, each
    with its ``host_time_ns,offset,length`` index beside it.

    ``write(data, t_ns)`` is called by one driver thread; ``sync()`` and
    ``segments()`` by the recorder's housekeeping thread.
    ``header(t_ns)`` (optional) gives the bytes that start every segment
    (the pcap global header); they get their own index row.
    """

    def __init__(self, root, folder: str, stem: str, ext: str, rotate_s: float = 60.0,
                 rotate_bytes: int = 512 << 20, header=None, on_rotate=None, index=True,
                 finalize=None):
        self.root = Path(root)
        self.folder = folder
        self.stem, self.ext = stem, ext
        self.rotate_ns = int(rotate_s * 1e9) if rotate_s else None
        self.rotate_bytes = int(rotate_bytes) if rotate_bytes else None
        self.header = header
        self.on_rotate = on_rotate
        self.with_index = index
        self.finalize = finalize        # f(path) once a segment is closed (WAV sizes)
        self._lock = threading.Lock()
        self._segs: list[_Segment] = []
        self._fd = self._ifd = None
        self._to_close: list[int] = []
        self._pending_line = None       # index bytes a full disk kept from being written
        self._rotate_requested = False
        self.total_bytes = 0
        self.failed = None

    # ---------------------------------------------------------------- driver side
    def _open_segment(self, t_ns):
        seq = len(self._segs)
        rel = f"{self.folder}/{segment_name(self.stem, seq, self.ext)}"
        rel_idx = rel + ".index.csv" if self.with_index else None
        fd = _open_new(self.root / rel)
        ifd = None
        try:
            if rel_idx:
                ifd = _open_new(self.root / rel_idx)
                _write_all(ifd, INDEX_HEADER, rel_idx)
        except BaseException:
            os.close(fd)
            if ifd is not None:
                os.close(ifd)
            raise
        seg = _Segment(rel, rel_idx, t_ns)
        with self._lock:
            if self._fd is not None:
                self._to_close.append(([x for x in (self._fd, self._ifd) if x is not None],
                                       self._segs[-1].file))
                self._segs[-1].closed = True
            self._fd, self._ifd = fd, ifd
            self._segs.append(seg)
        if self.header is not None:
            self._append(self.header(t_ns), t_ns)
        return seg

    def _append(self, data, t_ns):
        seg = self._segs[-1]
        off = seg.bytes
        try:
            n = _write_all(self._fd, data, seg.file)
        except DiskFull as err:
            seg.bytes += err.written
            self.total_bytes += err.written
            if err.written and self._ifd is not None:
                self._pending_line = f"{t_ns},{off},{err.written}\n".encode("ascii")
            self.failed = err
            raise
        seg.bytes += n
        self.total_bytes += n
        if seg.rows == 0 and seg.t0_ns > t_ns:
            seg.t0_ns = t_ns
        seg.t1_ns = t_ns
        if self._ifd is not None:
            line = f"{t_ns},{off},{n}\n".encode("ascii")
            try:
                _write_all(self._ifd, line, seg.index)
            except DiskFull as err:
                self._pending_line = line[err.written:]    # finish the cut line at close
                self.failed = err
                raise
            seg.rows += 1

    def write(self, data, t_ns: int) -> None:
        """Append one received chunk and its index row (raises DiskFull)."""
        if not data:
            return
        if self.failed is not None:
            raise self.failed
        if self._fd is None:
            self._open_segment(t_ns)
        else:
            seg = self._segs[-1]
            if self._rotate_requested or (
                    self.rotate_ns and t_ns - seg.t0_ns >= self.rotate_ns and seg.bytes) or (
                    self.rotate_bytes and seg.bytes + len(data) > self.rotate_bytes and seg.bytes):
                self._rotate_requested = False
                self._open_segment(t_ns)
                if self.on_rotate is not None:
                    self.on_rotate(self)
        self._append(data, t_ns)

    def request_rotate(self):
        self._rotate_requested = True

    def close(self) -> None:
        """Write an index row left pending by a full disk, fsync and close."""
        with self._lock:
            fd, ifd = self._fd, self._ifd
            self._fd = self._ifd = None
            old, self._to_close = self._to_close, []
            if self._segs:
                self._segs[-1].closed = True
        if self._pending_line is not None and ifd is not None:
            try:
                _write_all(ifd, self._pending_line, self._segs[-1].index)
                self._segs[-1].rows += 1
                self._pending_line = None
            except OSError:
                pass
        last = self._segs[-1].file if self._segs and fd is not None else None
        self._close_segments(old + ([([x for x in (fd, ifd) if x is not None], last)]
                                    if last else []))
        fsync_dir(self.root / self.folder)

    def _close_segments(self, items) -> None:
        for fds, rel in items:
            for x in fds:
                _fsync_close(x)
            if self.finalize is not None and rel:
                try:
                    self.finalize(self.root / rel)
                except (OSError, ValueError):
                    pass

    # ------------------------------------------------------------ recorder side
    def sync(self) -> None:
        """fsync the open segment (through duplicated descriptors, so the
        driver thread never waits) and close rotated segments."""
        with self._lock:
            dups = [os.dup(x) for x in (self._fd, self._ifd) if x is not None]
            old, self._to_close = self._to_close, []
        self._close_segments(old)
        if old:
            fsync_dir(self.root / self.folder)
        for x in dups:
            _fsync_close(x)

    def segments(self) -> list[dict]:
        with self._lock:
            return [s.as_dict() for s in self._segs]

    def files(self) -> list[str]:
        with self._lock:
            return [s.file for s in self._segs]


class FrameStreamWriter:
    """A frame stream: one file per frame (and per eye for a stereo pair) and
    an appended index CSV (``frame,host_time_ns,file`` or
    ``frame,host_time_ns,left,right``). Frame files stay open until the next
    ``sync()`` fsyncs them; the index is one ``os.write`` per row."""

    def __init__(self, root, folder: str, fields, subfolders=()):
        self.root = Path(root)
        self.folder = folder
        self.fields = tuple(fields)
        self.index = f"{folder}/index.csv"
        for sub in subfolders:
            (self.root / folder / sub).mkdir(parents=True, exist_ok=True)
        (self.root / folder).mkdir(parents=True, exist_ok=True)
        self._ifd = None
        self._open_index()
        self._lock = threading.Lock()
        self._pending: list[int] = []
        self._dirs: set = set()
        self._pending_line = None
        self.frames = 0
        self.total_bytes = 0
        self.t0_ns = self.t1_ns = None
        self.failed = None

    def _open_index(self):
        path = self.root / self.index
        if path.exists():       # restarted stream (sensor stopped and started again)
            self._ifd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
        else:
            self._ifd = _open_new(path)
            _write_all(self._ifd, (",".join(self.fields) + "\n").encode("ascii"), self.index)

    def write_frame(self, files: dict, row: tuple, t_ns: int) -> None:
        """*files*: relative path (inside the stream folder) -> encoded bytes;
        *row*: the index values in ``fields`` order."""
        if self.failed is not None:
            raise self.failed
        if self._ifd is None:
            with self._lock:
                self._open_index()
        fds = []
        try:
            for rel, data in files.items():
                fd = _open_new(self.root / self.folder / rel)
                fds.append(fd)
                self.total_bytes += _write_all(fd, data, f"{self.folder}/{rel}")
            line = (",".join(str(v) for v in row) + "\n").encode("ascii")
            try:
                _write_all(self._ifd, line, self.index)
            except DiskFull as err:
                self._pending_line = line[err.written:] if err.written else None
                raise
        except DiskFull as err:
            self.failed = err
            raise
        finally:
            with self._lock:
                self._pending += fds
                self._dirs.update(str(Path(rel).parent) for rel in files)
        self.frames += 1
        self.t0_ns = t_ns if self.t0_ns is None else self.t0_ns
        self.t1_ns = t_ns

    def sync(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
            dirs, self._dirs = self._dirs, set()
            dup = os.dup(self._ifd) if self._ifd is not None else None
        for fd in pending:
            _fsync_close(fd)
        for sub in dirs:
            fsync_dir(self.root / self.folder / sub)
        if dup is not None:
            _fsync_close(dup)

    def close(self) -> None:
        self.sync()
        with self._lock:
            ifd, self._ifd = self._ifd, None
        if self._pending_line and ifd is not None:
            try:
                _write_all(ifd, self._pending_line, self.index)
                self.frames += 1
            except OSError:
                pass
            self._pending_line = None
        if ifd is not None:
            _fsync_close(ifd)
        for sub in (self.root / self.folder).iterdir():
            if sub.is_dir():
                fsync_dir(sub)
        fsync_dir(self.root / self.folder)

    def segments(self) -> list[dict]:
        return [{"file": self.index, "frames": self.frames, "bytes": self.total_bytes,
                 "t0_ns": self.t0_ns, "t1_ns": self.t1_ns}]

    def files(self) -> list[str]:
        return [self.index]


# ---------------------------------------------------------------- pcap framing
# Hand-written: the Ouster SDK's pcap recorder (ouster.sdk.pcap.record) buffers
# inside C++ with no flush or fsync hook, so a crash could lose more than the
# last second; the classic libpcap file format is 40 lines. Nanosecond pcap
# (magic 0xA1B23C4D), Ethernet + IPv4 + UDP framing, readable by ouster-sdk,
# Wireshark and tcpdump.
PCAP_NS_MAGIC = 0xA1B23C4D
LINKTYPE_ETHERNET = 1


def pcap_global_header(snaplen: int = 65535) -> bytes:
    return struct.pack("<IHHiIII", PCAP_NS_MAGIC, 2, 4, 0, 0, snaplen, LINKTYPE_ETHERNET)


def _ip_checksum(header: bytes) -> int:
    s = sum(struct.unpack(f"!{len(header) // 2}H", header))
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def pcap_udp_record(payload: bytes, t_ns: int, src: tuple, dst: tuple) -> bytes:
    """One pcap record: a UDP datagram from *src* to *dst* ((ip, port)),
    stamped with host time *t_ns*."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0)
    total = 20 + len(udp) + len(payload)
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, total & 0xFFFF, 0, 0x4000, 64, 17, 0,
                     bytes(map(int, src[0].split("."))), bytes(map(int, dst[0].split("."))))
    ip = ip[:10] + struct.pack("!H", _ip_checksum(ip)) + ip[12:]
    eth = b"\x00\x00\x00\x00\x00\x02" + b"\x00\x00\x00\x00\x00\x01" + b"\x08\x00"
    frame = eth + ip + udp
    n = len(frame) + len(payload)
    sec, ns = divmod(int(t_ns), 1_000_000_000)
    return struct.pack("<IIII", sec, ns, n, n) + frame + payload


# ---------------------------------------------------------------- WAV framing
def wav_header(sample_rate: int, channels: int, sample_width: int) -> bytes:
    """The 44-byte PCM WAV header of a segment, written by the standard ``wave``
    module (as the simulator's WAVs are) and saying 0 frames: capture appends
    the samples as they arrive and :func:`patch_wav_sizes` sets the sizes."""
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(sample_width)
        w.setframerate(sample_rate)
    return buf.getvalue()


def patch_wav_sizes(path) -> int:
    """Set the RIFF and data sizes of a WAV written while recording (the
    header written at open says 0 frames). Returns the number of frames.

    By hand, not with ``wave``: ``wave`` writes a file it holds open from its
    header to its last frame, while a capture segment is appended to by the
    recorder (fsynced as it grows, so a crash keeps the samples) and
    patched afterwards, possibly by ``capture recover`` after a kill."""
    with open(path, "r+b") as fh:
        head = fh.read(44)
        if len(head) < 44 or head[:4] != b"RIFF" or head[36:40] != b"data":
            raise ValueError(f"{path}: not a WAV written by capture")
        channels, _, _, block, _ = struct.unpack("<HIIHH", head[22:36])
        size = os.fstat(fh.fileno()).st_size
        data = (size - 44) // block * block
        fh.seek(4)
        fh.write(struct.pack("<I", 36 + data))
        fh.seek(40)
        fh.write(struct.pack("<I", data))
        fh.flush()
        os.fsync(fh.fileno())
    return data // block


class SpaceReserve:
    """A small file that is deleted when the disk fills up, so the final index
    rows and the manifest still fit."""

    def __init__(self, folder, nbytes: int = 4 << 20):
        self.path = Path(folder) / ".capture-reserve"
        self.nbytes = int(nbytes)
        self.active = False
        if self.nbytes <= 0:
            return
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                try:
                    os.posix_fallocate(fd, 0, self.nbytes)
                except OSError:
                    os.write(fd, b"\0" * self.nbytes)
                os.fsync(fd)
            finally:
                os.close(fd)
            self.active = True
        except OSError as err:
            try:
                self.path.unlink()
            except OSError:
                pass
            raise DiskFull(self.path) from err

    def release(self) -> None:
        if self.path.exists():
            try:
                self.path.unlink()
            except OSError:
                pass
        self.active = False


class CsvAppender:
    """An appended CSV index (header + one ``os.write`` per row), fsynced by
    ``sync()``; a restarted stream appends to the existing file."""

    def __init__(self, root, rel: str, fields):
        self.root = Path(root)
        self.rel = rel
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
        else:
            self._fd = _open_new(path)
            _write_all(self._fd, (",".join(fields) + "\n").encode("ascii"), rel)
        self._lock = threading.Lock()
        self.rows = 0

    def append(self, row) -> None:
        _write_all(self._fd, (",".join(str(v) for v in row) + "\n").encode("ascii"), self.rel)
        self.rows += 1

    def sync(self) -> None:
        with self._lock:
            dup = os.dup(self._fd) if self._fd is not None else None
        if dup is not None:
            _fsync_close(dup)

    def close(self) -> None:
        with self._lock:
            fd, self._fd = self._fd, None
        if fd is not None:
            _fsync_close(fd)
