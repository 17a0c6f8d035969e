"""Serial-port drivers (pyserial): open with clear errors, read every byte as
it arrives, reconnect when the port goes away (USB unplug), and tell a
wrong baud rate from a silent device at start."""
from __future__ import annotations

import errno
import os
import select
import time

from .base import ConfigError, Driver

try:
    import serial
    import serial.tools.list_ports
except ImportError:  # pragma: no cover - pyserial is in requirements.txt
    serial = None

COMMON_BAUDS = (9600, 38400, 115200, 230400, 460800, 921600)
SERIAL_DEFAULTS = {
    "port": None,            # /dev/ttyACM0, /dev/serial/by-id/..., or sim://NAME
    "baud": 115200,
    "check_s": None,         # seconds to wait for a first valid message (recorder.check_s)
    "stall_s": 1.0,          # no byte for this long while connected: log a gap
    "probe_bauds": list(COMMON_BAUDS),   # tried after a garbage start, for the message only
}


def available_ports() -> list[str]:
    ports = []
    if serial is not None:
        ports = sorted(p.device for p in serial.tools.list_ports.comports())
    by_id = "/dev/serial/by-id"
    if os.path.isdir(by_id):
        ports += sorted(os.path.join(by_id, p) for p in os.listdir(by_id))
    return ports


class SerialDriver(Driver):
    PROTOCOL = "serial"

    @classmethod
    def validate(cls, name, opts):
        if not opts.get("port"):
            raise ConfigError(f"sensor {name}: \"port\" is required (e.g. /dev/ttyACM0, "
                              f"/dev/serial/by-id/..., or sim://{name}).")
        if not isinstance(opts.get("baud"), int) or opts["baud"] <= 0:
            raise ConfigError(f"sensor {name}: \"baud\" must be a positive integer, "
                              f"not {opts.get('baud')!r}.")

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self.ser = None
        self.port = None
        self.baud = int(self.opt["baud"])
        self._connected_at = None

    # ------------------------------------------------------------------ ports
    def open_port(self, baud=None):
        if serial is None:
            raise ConfigError(f"{self.name}: serial sensors need the Python package pyserial "
                              f"(pip install pyserial).")
        self.port = str(self.ctx.resolve(self.opt["port"]))
        baud = int(baud or self.baud)
        try:
            ser = serial.Serial(self.port, baud, timeout=0, write_timeout=1.0, exclusive=True)
        except serial.SerialException as err:
            raise ConfigError(self._open_error(err)) from None
        except (OSError, ValueError) as err:
            raise ConfigError(f"{self.name}: cannot open serial port {self.port} at {baud} baud: "
                              f"{err}") from None
        self.info["port"] = self.port
        self.info["baud"] = baud
        return ser

    def _open_error(self, err) -> str:
        code = getattr(err, "errno", None)
        text = str(err)
        if not os.path.exists(self.port) or code == errno.ENOENT:
            ports = available_ports()
            have = ", ".join(ports) if ports else "none found"
            return (f"{self.name}: serial port {self.port} does not exist (is the device "
                    f"plugged in?). Serial ports on this host: {have}.")
        if code == errno.EACCES or "Permission denied" in text:
            return (f"{self.name}: no permission to open {self.port}: add the user to the "
                    f"'dialout' group (sudo usermod -aG dialout $USER) and log in again.")
        if "exclusively lock" in text or code == errno.EBUSY:
            return f"{self.name}: {self.port} is in use by another program (gpsd, ModemManager?)."
        return f"{self.name}: cannot open serial port {self.port}: {text}"

    def read_chunk(self, timeout: float = 0.02):
        """(bytes, host_time_ns) of what arrived, or None after *timeout*.
        Raises serial.SerialException / OSError when the device goes away."""
        r, _, _ = select.select([self.ser.fileno()], [], [], timeout)
        if not r:
            return None
        data = self.ser.read(65536)
        t = self.clock.now_ns()
        return (data, t) if data else None

    def send(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def pump(self, seconds: float, until=None) -> None:
        """Read (and record) for *seconds*, or until ``until()`` is true."""
        deadline = time.monotonic() + seconds
        while not self.stopping:
            if until is not None and until():
                return
            left = deadline - time.monotonic()
            if left <= 0:
                return
            got = self.read_chunk(min(0.02, left))
            if got:
                self.record(*got)
                self.on_data(*got)

    # ------------------------------------------------------------ subclass API
    def on_data(self, data: bytes, t_ns: int) -> None:
        """Parse for live status (never needed to store the bytes)."""

    def valid_messages(self) -> int:
        return self.counters["units"]

    @staticmethod
    def count_valid(data: bytes) -> int:
        """Valid protocol messages in *data* (for probing the baud)."""
        return 0

    def probe_request(self) -> bytes:
        """Bytes that make the device answer at once (a poll), for probing."""
        return b""

    def configure(self) -> None:
        """Send the configuration commands (after the port is open)."""

    def on_reconnected(self) -> None:
        """Re-apply what a power cycle may have reset."""

    def teardown(self):
        if self.ser is not None:
            try:
                self.ser.close()
            except Exception:
                pass
            self.ser = None

    # ---------------------------------------------------------------- lifecycle
    def setup(self):
        self.ser = self.open_port()
        self._connected_at = time.monotonic()
        self.configure()
        self.check_answers()

    def check_answers(self):
        wait = self.check_s()
        self.pump(wait, until=lambda: self.valid_messages() > 0)
        if self.valid_messages() > 0 or self.stopping:
            return
        time.sleep(0.05)     # a parser thread may still be on the last chunk
        if self.valid_messages() > 0:
            return
        n = self.counters["bytes"]
        if n == 0:
            raise ConfigError(
                f"{self.name}: no data from {self.port} at {self.baud} baud in {wait:g} s: "
                f"is the device connected and powered, is this its port, and is it set to "
                f"send (for a {self.PROTOCOL} device: output enabled)?")
        hint = self._probe_hint()
        raise ConfigError(
            f"{self.name}: {self.port} at {self.baud} baud sends bytes ({n} in {wait:g} s) but "
            f"no valid {self.PROTOCOL} message: that is what a wrong baud rate looks like.{hint}")

    def _probe_hint(self) -> str:
        self.teardown()
        tried = []
        for baud in self.opt.get("probe_bauds") or ():
            if baud == self.baud:
                continue
            tried.append(str(baud))
            try:
                ser = self.open_port(baud)
            except ConfigError:
                continue
            data = bytearray()
            deadline = time.monotonic() + 0.4
            try:
                if self.probe_request():
                    ser.write(self.probe_request())
                while time.monotonic() < deadline:
                    r, _, _ = select.select([ser.fileno()], [], [], 0.05)
                    if r:
                        data += ser.read(65536)
            except (OSError, serial.SerialException):
                pass
            finally:
                ser.close()
            if self.count_valid(bytes(data)) > 0:
                return f" At {baud} baud it sends valid {self.PROTOCOL} messages: set \"baud\": {baud}."
        if tried:
            return f" No other baud ({', '.join(tried)}) gave valid messages either: is this the right device?"
        return ""

    def loop(self):
        stall_ns = int(float(self.opt.get("stall_s") or 0) * 1e9)
        stalled_since = None
        while not self.stopping:
            try:
                got = self.read_chunk(0.02)
            except (OSError, serial.SerialException) as err:
                self._reconnect(err)
                continue
            if got:
                data, t = got
                if stalled_since is not None:
                    self.event("gap", t0_ns=stalled_since, t1_ns=t,
                               gap_s=round((t - stalled_since) / 1e9, 3),
                               reason="no data (device connected)")
                    stalled_since = None
                self.record(data, t)
                self.on_data(data, t)
            elif stall_ns and self.last_data_ns is not None and stalled_since is None:
                if self.clock.now_ns() - self.last_data_ns > stall_ns:
                    stalled_since = self.last_data_ns

    def _reconnect(self, err) -> None:
        t_lost = self.clock.now_ns()
        last = self.last_data_ns
        self.state = "reconnecting"
        self.event("disconnected", reason=str(err))
        self.teardown()
        poll = float(self.ctx.recorder["reconnect_poll_s"]) or 0.05
        while not self.stopping:
            time.sleep(poll)
            try:
                self.ser = self.open_port()
                break
            except ConfigError:
                continue
        if self.ser is None:
            return
        t_back = self.clock.now_ns()
        self.counters["reconnects"] += 1
        self.state = "recording"
        self.event("reconnected", t0_ns=last if last is not None else t_lost, lost_ns=t_lost,
                   back_ns=t_back, gap_s=round((t_back - (last or t_lost)) / 1e9, 3),
                   reconnect_s=round((t_back - t_lost) / 1e9, 3), reason=str(err))
        try:
            self.on_reconnected()
        except ConfigError as cerr:
            self.event("warning", message=str(cerr))
