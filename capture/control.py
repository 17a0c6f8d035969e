"""Controlling a running recorder without a screen.

* ``ControlServer``: a UNIX socket; a client sends one line (a command) and
  reads one JSON line back. ``send_command(path, "status")`` is the client
  (``python capture ctl SOCKET status`` on the command line).
* ``KeypadListener``: a macro keypad. Either a Linux input device
  (``/dev/input/event*``, through python-evdev, key names like ``KEY_F13``)
  or a character stream — ``stdin``, a tty or a FIFO — where each character
  typed is a key (a keypad in keyboard mode types ``1``, ``2``...). Each key
  is looked up in the configuration's bindings.

Commands (the same for the socket, the keypad and ``Recorder.command``)::

    status | stop | quit | rotate | mark TEXT | key KEY
    start NAME | stop NAME | toggle NAME      (NAME may be "all")
"""
from __future__ import annotations

import json
import os
import select
import socket
import stat
import sys
import threading

from ..algorithms.progress import UserError

VERBS = ("status", "stop", "quit", "start", "toggle", "rotate", "mark", "key")


def parse_command(text: str, sensors) -> tuple[str, str]:
    """(verb, argument) or UserError naming the problem."""
    parts = str(text).strip().split(None, 1)
    if not parts:
        raise UserError("empty command")
    verb, arg = parts[0].lower(), (parts[1].strip() if len(parts) > 1 else "")
    if verb not in VERBS:
        raise UserError(f"unknown command {verb!r}; one of {', '.join(VERBS)}")
    if verb in ("start", "toggle") and not arg:
        raise UserError(f"{verb} needs a sensor name (or all)")
    if verb in ("start", "stop", "toggle") and arg and arg != "all" and arg not in sensors:
        raise UserError(f"no sensor named {arg!r}; sensors: {', '.join(sensors)}")
    return verb, arg


class ControlServer:
    def __init__(self, path, handler, log=print):
        self.path = str(path)
        self.handler = handler
        self.log = log
        if len(os.fsencode(self.path)) > 100:
            raise UserError(f"control socket path {self.path} is too long for a UNIX socket "
                            f"(over 100 bytes): set recorder.control_socket to a shorter path.")
        if os.path.exists(self.path):
            if stat.S_ISSOCK(os.stat(self.path).st_mode):
                os.unlink(self.path)
            else:
                raise UserError(f"control socket path {self.path} exists and is not a socket.")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(self.path)
        self.sock.listen(4)
        self.sock.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="capture-control", daemon=True)
        self._thread.start()

    def _serve(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(2.0)
                try:
                    data = b""
                    while b"\n" not in data and len(data) < 4096:
                        chunk = conn.recv(4096)
                        if not chunk:
                            break
                        data += chunk
                    reply = self.handler(data.decode("utf-8", "replace").strip())
                    conn.sendall((json.dumps(reply) + "\n").encode("utf-8"))
                except Exception as err:  # a broken client must not stop the recorder
                    self.log(f"control: {err}")

    def close(self):
        self._stop.set()
        try:
            self.sock.close()
        finally:
            self._thread.join(1.0)
            try:
                os.unlink(self.path)
            except OSError:
                pass


def send_command(path, command: str, timeout: float = 10.0) -> dict:
    """Send one command to a recorder's control socket; returns its reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        try:
            s.connect(str(path))
        except OSError as err:
            raise UserError(f"no recorder listening on {path}: {err}") from None
        s.sendall(command.strip().encode("utf-8") + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return json.loads(data.decode("utf-8"))


class KeypadListener:
    """Reads key presses and calls ``on_key(name)`` for each."""

    def __init__(self, device, on_key, log=print):
        self.device = str(device)
        self.on_key = on_key
        self.log = log
        self._stop = threading.Event()
        self._fd = None
        self._evdev = None
        self._tty_state = None
        if self.device.startswith("/dev/input/"):
            try:
                import evdev
            except ImportError:
                raise UserError(f"keypad {self.device}: reading an input device needs the Python "
                                f"package evdev (pip install evdev); or use \"stdin\" or a FIFO "
                                f"with a keypad in keyboard mode.") from None
            try:
                self._evdev = evdev.InputDevice(self.device)
            except OSError as err:
                raise UserError(f"keypad {self.device}: cannot open it ({err}): is it paired and "
                                f"is the user in the 'input' group?") from None
        elif self.device == "stdin":
            self._fd = sys.stdin.fileno()
            if os.isatty(self._fd):
                import termios
                import tty
                self._tty_state = termios.tcgetattr(self._fd)
                tty.setcbreak(self._fd)
        else:
            if not os.path.exists(self.device):
                raise UserError(f"keypad device {self.device} does not exist.")
            # O_RDWR keeps a FIFO open when its writer goes away (no EOF spin)
            self._fd = os.open(self.device, os.O_RDWR | os.O_NONBLOCK | os.O_NOCTTY)
        self._thread = threading.Thread(target=self._run, name="capture-keypad", daemon=True)
        self._thread.start()

    def _run(self):
        if self._evdev is not None:
            from evdev import ecodes
            while not self._stop.is_set():
                r, _, _ = select.select([self._evdev.fd], [], [], 0.2)
                if not r:
                    continue
                try:
                    for ev in self._evdev.read():
                        if ev.type == ecodes.EV_KEY and ev.value == 1:
                            name = ecodes.KEY.get(ev.code, str(ev.code))
                            self.on_key(name[0] if isinstance(name, list) else name)
                except OSError as err:
                    self.log(f"keypad {self.device}: {err}")
                    return
            return
        while not self._stop.is_set():
            r, _, _ = select.select([self._fd], [], [], 0.2)
            if not r:
                continue
            try:
                data = os.read(self._fd, 256)
            except BlockingIOError:
                continue
            except OSError as err:
                self.log(f"keypad {self.device}: {err}")
                return
            if not data and self.device == "stdin":
                return
            for ch in data.decode("utf-8", "replace"):
                if not ch.isspace():
                    self.on_key(ch)

    def close(self):
        self._stop.set()
        self._thread.join(1.0)
        if self._tty_state is not None:
            import termios
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._tty_state)
        if self._fd is not None and self.device != "stdin":
            os.close(self._fd)
        if self._evdev is not None:
            self._evdev.close()
