"""A serial device on a pseudo-terminal (``os.openpty``).

The driver opens ``path``, a symlink to the pty's slave (as udev's
``/dev/serial/by-id/...`` links point at ``/dev/ttyACM0``). ``unplug()``
removes the link and closes the pty (the driver's reads fail with EIO, as
for a USB device pulled out); ``plug()`` makes a new pty behind the same
link. The device "talks" at ``baud``: when the driver's line settings (the
pty's termios speed, shared by both ends) differ, it sends garbage instead,
as a UART at the wrong baud does, and does not understand commands.
"""
from __future__ import annotations

import errno
import fcntl
import os
import random
import select
import struct
import termios
import threading
import time
import tty
from pathlib import Path

from ...algorithms.atomic import atomic_path

_SPEEDS = {getattr(termios, f"B{b}"): b for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600,
                                                   115200, 230400, 460800, 921600)
           if hasattr(termios, f"B{b}")}
# Garbage never holds a UBX (B5), NMEA ($), RTCM (D3) or WitMotion (55) header
# byte, so the tests' garbage counts are exact and never form a message.
SAFE_GARBAGE = bytes(b for b in range(256) if b not in (0x55, 0xB5, 0x24, 0xD3, 0x0A, 0x0D))


def garbage(n: int, rng: random.Random) -> bytes:
    return bytes(rng.choice(SAFE_GARBAGE) for _ in range(n))


class PtySerialDevice:
    def __init__(self, path, baud: int = 115200, keep_sent: bool = True, seed: int = 0):
        self.path = Path(path)
        self.baud = int(baud)
        self.keep_sent = keep_sent
        self.sent = bytearray()          # every byte the driver could read, in order
        self.sent_ok = 0                 # bytes sent at the right baud
        self.garbage_sent = 0            # bytes of garbage (wrong baud or injected)
        self.overruns = 0                # bytes dropped: nobody reading (pty full)
        self.dropped_unplugged = 0
        self.unheard = 0                 # bytes "sent" while no driver had the port open
        self.plug_times_ns = []
        self.unplug_times_ns = []
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._master = self._slave = None
        self._inbuf = bytearray()

    # ---------------------------------------------------------- connection
    @property
    def connected(self) -> bool:
        return self._master is not None

    def plug(self) -> None:
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            speed = {v: k for k, v in _SPEEDS.items()}.get(self.baud, termios.B115200)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            fl = fcntl.fcntl(master, fcntl.F_GETFL)
            fcntl.fcntl(master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(self.path, suffix="") as tmp:   # the /dev path appears whole
                os.symlink(os.ttyname(slave), tmp)
            self._slave_name = os.ttyname(slave)
            os.close(slave)        # held open only by the driver: the master then sees it attach
            self._master, self._slave = master, None
            self._attached_at = None
            self.plug_times_ns.append(time.time_ns())

    def unplug(self, drain_s: float = 1.0) -> None:
        """Pull the plug once the driver has read what was sent (bytes still
        in the pty when it closes are lost, as on a real USB line)."""
        with self._lock:
            if self._master is None:
                return
            self.drain(drain_s)
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            os.close(self._master)
            self._master = None
            self._attached_at = None
            self.unplug_times_ns.append(time.time_ns())

    def drain(self, timeout: float = 1.0, settle: float = 0.05) -> bool:
        """Wait until the driver has read everything: no unread byte for
        *settle* seconds (pty data reaches the reader's queue asynchronously)."""
        deadline = time.monotonic() + timeout
        quiet_since = None
        while time.monotonic() < deadline:
            if self.unread() > 0:
                quiet_since = None
            elif quiet_since is None:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since >= settle:
                return True
            time.sleep(0.005)
        return False

    def _hangup(self) -> bool:
        """No process has the slave open (the master reports POLLHUP)."""
        p = select.poll()            # one per call: poll objects are not thread-safe
        p.register(self._master, select.POLLHUP)
        return any(ev & select.POLLHUP for _, ev in p.poll(0))

    def attached(self) -> bool:
        """A driver has the port open (for at least 30 ms: pyserial flushes
        the input queue right after opening it)."""
        with self._lock:
            if self._master is None:
                return False
            if self._hangup():
                self._attached_at = None
                return False
            now = time.monotonic()
            if self._attached_at is None:
                self._attached_at = now
            return now - self._attached_at >= 0.03

    def unread(self) -> int:
        """Bytes written and not yet read by the driver."""
        with self._lock:
            if self._master is None or self._hangup():
                return 0
            try:
                fd = os.open(self._slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError:
                return 0
            try:
                return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
            finally:
                os.close(fd)

    def line_baud(self) -> int | None:
        """The baud the driver set on the line (termios speed)."""
        with self._lock:
            if self._master is None:
                return None
            return _SPEEDS.get(termios.tcgetattr(self._master)[4])

    def baud_ok(self) -> bool:
        return self.line_baud() == self.baud

    # ---------------------------------------------------------------- I/O
    def write(self, data: bytes, garbage_ok: bool = False) -> int:
        """Send *data* (garbage instead when the line's baud is wrong)."""
        with self._lock:
            if self._master is None:
                self.dropped_unplugged += len(data)
                return 0
            if not self.attached():
                self.unheard += len(data)      # nobody has the port open
                return 0
            if not self.baud_ok():
                data = garbage(len(data), self._rng)
                garbage_ok = True
            view = memoryview(data)
            done = 0
            while done < len(view):
                try:
                    done += os.write(self._master, view[done:])
                except BlockingIOError:
                    self.overruns += len(view) - done
                    break
                except OSError as err:
                    if err.errno == errno.EIO:
                        break
                    raise
            sent = bytes(view[:done])
            if self.keep_sent:
                self.sent += sent
            if garbage_ok:
                self.garbage_sent += done
            else:
                self.sent_ok += done
            return done

    def read_input(self) -> bytes:
        """What the driver sent to the device (commands); b'' if nothing.
        At the wrong baud the device cannot understand it: dropped."""
        with self._lock:
            if self._master is None:
                return b""
            try:
                data = os.read(self._master, 4096)
            except OSError:            # EAGAIN, or EIO while nobody has the port open
                return b""
            if data:                   # the driver writes: its open (and input flush) is done
                self._attached_at = time.monotonic() - 1.0
            return data if self.baud_ok() else b""

    def close(self) -> None:
        self.unplug(drain_s=0.2)


class Ticker:
    """Calls ``tick(now)`` at *rate_hz* on its own thread, catching up (all
    due ticks) when late, so the average rate is exact."""

    def __init__(self, rate_hz, tick, name="sim"):
        self.rate_hz = float(rate_hz)
        self.tick = tick
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self):
        self._thread.start()

    def _run(self):
        nxt = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now < nxt:
                self._stop.wait(min(nxt - now, 0.05))
                continue
            self.tick(now)
            nxt += 1.0 / self.rate_hz
            if now - nxt > 1.0:          # far behind (suspended): do not burst
                nxt = now

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)


class SimulatedSerialSensor:
    """Lifecycle shared by the simulated serial sensors: a pty device ``dev``
    and a ``_ticker`` that answers commands and emits data."""
    dev: PtySerialDevice
    _ticker: Ticker

    @property
    def path(self):
        return str(self.dev.path)

    def start(self):
        self.dev.plug()
        self._ticker.start()
        return self

    def quiesce(self, timeout=1.0):
        """Stop sending; return once the driver has read every byte."""
        self._ticker.stop()
        self.dev.drain(timeout)

    def stop(self):
        self._ticker.stop()
        self.dev.close()
