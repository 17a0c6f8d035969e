"""Command line of the capture module (docs/capture.md)::

    python capture demo   [--output DIR] [--duration S]       # simulated devices, no hardware
    python capture record --config FILE --output DIR [--duration S]
    python capture ctl    SOCKET COMMAND...                   # status, stop, toggle imu, ...
    python capture check  DIR                                 # re-read a recording
    python capture recover DIR                                # close one a crash left open

(``python capture`` from the plugin folder; ``python -m street2gis.capture``
where the plugin is installed.)
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from ..algorithms.progress import Progress, UserError

HERE = Path(__file__).resolve().parent
EXAMPLE_SIM = HERE / "example_sim_config.json"


def _echo(line):
    sys.stderr.write(line + "\n")      # one write: lines from threads do not mix
    sys.stderr.flush()


def _progress(quiet):
    last = [0.0]

    def on_progress(fraction, message):
        if quiet or not message or time.monotonic() - last[0] < 1.0:
            return
        last[0] = time.monotonic()
        _echo(message)
    return Progress(on_progress)


def _run(config, output, duration, quiet=False):
    from .recorder import Recorder
    rec = Recorder(config, output, echo=None if quiet else _echo)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda s, f: rec.request_stop(f"SIG{signal.Signals(s).name[3:]}"))
    rec.start()
    try:
        rec.run(duration, _progress(quiet))
    finally:
        rec.stop()
    return rec


def cmd_record(a):
    rec = _run(a.config, a.output, a.duration, a.quiet)
    print(json.dumps(rec.summary(), indent=1))
    return 0 if rec.status == "complete" else 1


def cmd_demo(a):
    from .readback import check_recording
    out = Path(a.output)
    _echo(f"recording {a.duration:g} s from simulated devices ({a.config}) into {out}")
    rec = _run(a.config, out, a.duration, a.quiet)
    sent = rec.sims.stats() if rec.sims is not None else {}
    report = check_recording(out)
    print(f"recording {out}: {rec.status}")
    for name, r in report["sensors"].items():
        d = rec.drivers.get(name)
        got = f"{d.counters['units']} {d.UNIT}" if d else ""
        s = sent.get(name, {})
        src = d.extra_status().get("source", {}) if d is not None else {}
        sent_n = s.get("epochs_sent", s.get("samples_sent", s.get("frames_sent", src.get("produced"))))
        extra = f", sent {sent_n}" if sent_n is not None else ""
        size = f"{r.get('bytes', 0)} bytes" if "bytes" in r else f"{r.get('frames')} frames"
        print(f"  {name}: recorded {got}{extra}; {size}, host times monotonic: {r['monotonic']}"
              + (f", problems: {r['problems']}" if r.get("problems") else ""))
    print(f"manifest: {out / 'recording.json'}   check again: python capture check {out}")
    return 0 if rec.status == "complete" else 1


def cmd_ctl(a):
    from .control import send_command
    print(json.dumps(send_command(a.socket, " ".join(a.command)), indent=1))
    return 0


def cmd_check(a):
    from .readback import check_recording
    print(json.dumps(check_recording(a.folder), indent=1))
    return 0


def cmd_recover(a):
    from .readback import recover
    print(json.dumps(recover(a.folder), indent=1))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="capture", description="Street2GIS capture: record sensors "
                                "into a recording folder (docs/capture.md).")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="record with a configuration file")
    r.add_argument("--config", required=True)
    r.add_argument("--output", required=True)
    r.add_argument("--duration", type=float, default=0.0, help="seconds; 0 = until stopped")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(fn=cmd_record)
    d = sub.add_parser("demo", help="record from simulated devices (no hardware needed)")
    d.add_argument("--config", default=str(EXAMPLE_SIM))
    d.add_argument("--output", default="capture-demo")
    d.add_argument("--duration", type=float, default=20.0)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(fn=cmd_demo)
    c = sub.add_parser("ctl", help="send a command to a running recorder")
    c.add_argument("socket")
    c.add_argument("command", nargs="+")
    c.set_defaults(fn=cmd_ctl)
    k = sub.add_parser("check", help="re-read a recording and report")
    k.add_argument("folder")
    k.set_defaults(fn=cmd_check)
    v = sub.add_parser("recover", help="close a recording left open by a crash")
    v.add_argument("folder")
    v.set_defaults(fn=cmd_recover)
    a = p.parse_args(argv)
    try:
        return a.fn(a)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
