"""Capture (issue 6): drivers, recorder, faults and configuration errors,
against simulated devices (pseudo-terminals, loopback UDP, image folders).

The 60 s full-rate run is in test_capture_fullrate.py; every test here is a
few seconds. Each "Must show" line of the issue has its test named after it.
"""
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import wave
from pathlib import Path

import numpy as np
import pytest

from .conftest import ROOT, SHARED_DATA

from street2gis.algorithms.io.gnss import read_gnss
from street2gis.algorithms.io.recording_reader import read_witmotion
from street2gis.algorithms.progress import UserError
from street2gis.capture import storage
from street2gis.capture.config import load_config
from street2gis.capture.control import send_command
from street2gis.capture.readback import (check_recording, load_manifest, read_byte_stream,
                                         read_frame_index, recover)
from street2gis.capture.recorder import Recorder
from street2gis.capture.sim.gnss import GnssSim
from street2gis.capture.sim.imu import ImuSim

import pyubx2

GNSS_LOGS = SHARED_DATA / "gnss" if SHARED_DATA else None


# ---------------------------------------------------------------- helpers
def ubx_messages(data: bytes):
    """(identity, raw bytes) of every message pyubx2 frames in *data*."""
    import io
    out = []
    reader = pyubx2.UBXReader(io.BytesIO(data), protfilter=7, quitonerror=pyubx2.ERR_IGNORE)
    while True:
        try:
            raw, msg = reader.read()
        except Exception:
            continue
        if raw is None:
            return out
        out.append((getattr(msg, "identity", "?"), raw))


def gnss_sensor(name, port, **kw):
    return {"name": name, "type": "ublox", "port": str(port), "baud": 115200, "rate_hz": 10,
            "configure": True, **kw}


def imu_sensor(name, port, **kw):
    return {"name": name, "type": "witmotion", "port": str(port), "baud": 921600,
            "rate_hz": 200, "configure": True,
            "contents": ["time", "accel", "gyro", "angle", "mag"], **kw}


def config(sensors, **recorder):
    rc = {"control_socket": None, "check_s": 2.0, "min_free_mb": 0, "reserve_mb": 1,
          "log_status_s": 0}
    rc.update(recorder)
    return {"recorder": rc, "sensors": sensors}


class Sims:
    """Simulated devices in this process (the recorder may be another)."""

    def __init__(self, tmp):
        self.tmp = Path(tmp)
        self.devs = {}

    def gnss(self, name="gnss", **kw):
        self.devs[name] = GnssSim(self.tmp / "dev" / name, **kw).start()
        return self.devs[name]

    def imu(self, name="imu", **kw):
        kw.setdefault("rate_hz", 10.0)         # the module's factory rate; configure sets 200
        self.devs[name] = ImuSim(self.tmp / "dev" / name, **kw).start()
        return self.devs[name]

    def quiesce(self):
        for d in self.devs.values():
            d.quiesce(2.0)

    def stop(self):
        for d in self.devs.values():
            d.stop()


@pytest.fixture
def sims(tmp_path):
    s = Sims(tmp_path)
    yield s
    s.stop()


def run_recorder(cfg, out, seconds, sims=None, during=None):
    """Record in this process for *seconds*; *during(rec)* runs meanwhile.
    The simulated devices stop sending (and are drained) before the stop,
    so "sent" and "recorded" cover the same time."""
    rec = Recorder(cfg, out, stdin_keys=False)
    rec.start()
    try:
        if during is not None:
            during(rec)
        else:
            rec.run(seconds)
        if sims is not None:
            sims.quiesce()
    finally:
        rec.stop()
    return rec


def recorder_cmd(cfg_path, out, duration=0.0):
    return [sys.executable, str(ROOT / "capture"), "record", "--config", str(cfg_path),
            "--output", str(out), "--duration", str(duration), "--quiet"]


def wait_for(pred, timeout, step=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


# ------------------------------------------------------- configuration files
def test_configuration_file_errors_are_clear():
    with pytest.raises(UserError, match="type 'gps' is not one of"):
        load_config(config([{"name": "gnss", "type": "gps", "port": "/dev/x"}]))
    with pytest.raises(UserError, match="unknown option.*bauds"):
        load_config(config([{"name": "gnss", "type": "ublox", "port": "/dev/x", "bauds": 9600}]))
    with pytest.raises(UserError, match=r"200 Hz of 5 packet types needs at least 110000 baud"):
        load_config(config([imu_sensor("imu", "/dev/x", baud=9600)]))
    with pytest.raises(UserError, match="rate_hz 150 is not a WitMotion output rate"):
        load_config(config([imu_sensor("imu", "/dev/x", rate_hz=150)]))
    with pytest.raises(UserError, match="unknown u-blox configuration key"):
        load_config(config([gnss_sensor("gnss", "/dev/x", cfg={"CFG_NOT_A_KEY": 1})]))
    with pytest.raises(UserError, match="used twice"):
        load_config(config([gnss_sensor("gnss", "/a"), gnss_sensor("gnss", "/b")]))
    with pytest.raises(UserError, match="fsync_s must be in"):
        load_config(config([gnss_sensor("gnss", "/a")], fsync_s=2))
    cfg = load_config(ROOT / "capture" / "example_config.json")
    assert {s.type for s in cfg.sensors} == {"ublox", "witmotion", "ouster", "uvc", "wav"}
    load_config(ROOT / "capture" / "example_sim_config.json")


def test_configuration_errors_give_clear_messages_within_seconds(sims, tmp_path):
    """Unknown port, wrong baud (a device answering garbage at the wrong rate),
    a receiver that never answers, a NAK, no LiDAR packets, no camera: all
    sensors are checked in parallel and every message comes at once."""
    sims.imu("imu_fast", baud=921600)                 # the driver opens it at 9600
    sims.gnss("gnss_slow", baud=9600)                 # the driver opens it at 115200
    sims.gnss("gnss_mute", answer=False)              # never answers, sends nothing
    sims.gnss("gnss_nak", nak=True)
    dev = tmp_path / "dev"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        free_port = s.getsockname()[1]
    meta = SHARED_DATA / "lidar" / "OS-1-32-G_v2.1.1_1024x10.json"
    cfg = config([
        gnss_sensor("gnss_gone", "/dev/ttyNOPE7"),
        imu_sensor("imu_fast", dev / "imu_fast", baud=9600, rate_hz=None, configure=False),
        gnss_sensor("gnss_slow", dev / "gnss_slow"),
        gnss_sensor("gnss_mute", dev / "gnss_mute"),
        gnss_sensor("gnss_nak", dev / "gnss_nak"),
        {"name": "lidar", "type": "ouster", "metadata": str(meta), "lidar_port": free_port,
         "imu_port": 0},
        {"name": "cam", "type": "uvc", "device": "/dev/video99"},
    ], check_s=1.5)
    t0 = time.monotonic()
    with pytest.raises(UserError) as err:
        Recorder(cfg, tmp_path / "rec", stdin_keys=False).start()
    elapsed = time.monotonic() - t0
    text = str(err.value)
    print(f"\nconfiguration errors after {elapsed:.2f} s:\n{text}")
    assert elapsed < 8.0
    assert "gnss_gone: serial port /dev/ttyNOPE7 does not exist" in text
    assert "imu_fast:" in text and "wrong baud" in text
    assert 'At 921600 baud it sends valid WitMotion messages: set "baud": 921600' in text
    assert "gnss_slow:" in text and "wrong baud" in text
    assert 'At 9600 baud it sends valid UBX/NMEA messages: set "baud": 9600' in text
    assert "gnss_mute: no answer from" in text and "never acknowledged CFG-VALSET" in text
    assert "gnss_nak: the receiver on" in text and "rejected (ACK-NAK)" in text
    assert f"lidar: no UDP packets on UDP port {free_port}" in text
    assert "cam: OpenCV cannot open camera '/dev/video99'" in text
    man = load_manifest(tmp_path / "rec")
    assert man["capture"]["status"].startswith("failed: ")


def test_unknown_port_message_is_immediate(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(UserError, match="does not exist .is the device plugged in"):
        Recorder(config([imu_sensor("imu", "/dev/serial/by-id/usb-nothing")]), tmp_path / "r",
                 stdin_keys=False).start()
    assert time.monotonic() - t0 < 1.0


def test_missing_ouster_sdk_names_the_package(tmp_path, monkeypatch):
    from street2gis.capture.drivers import ouster as drv
    monkeypatch.setattr(drv, "_sdk", lambda: None)
    meta = SHARED_DATA / "lidar" / "OS-1-32-G_v2.1.1_1024x10.json"
    cfg = config([{"name": "lidar", "type": "ouster", "metadata": str(meta), "lidar_port": 0,
                   "imu_port": 0}])
    with pytest.raises(UserError, match=r"needs the Python package ouster-sdk \(pip install ouster-sdk"):
        Recorder(cfg, tmp_path / "r", stdin_keys=False).start()


def test_missing_sounddevice_names_the_package(tmp_path, monkeypatch):
    from street2gis.capture.drivers import audio
    monkeypatch.setattr(audio, "_sounddevice", lambda: None)
    with pytest.raises(UserError, match="needs the Python package sounddevice"):
        Recorder(config([{"name": "audio", "type": "wav"}]), tmp_path / "r",
                 stdin_keys=False).start()


# ------------------------------------------------------------- real logs
REAL_LOGS = ["ubx-pygpsdata-NAV.log", "ubx-pygpsdata-MIXED2.log", "ubx-pygpsdata-NMEA.log",
             "ubx-pygpsdata-BADCK2.log", "nmea-pygpsdata-nmea4.log", "nmea-pygpsdata-mixed.log"]


@pytest.mark.skipif(GNSS_LOGS is None, reason="../shared/data/real not available")
def test_replaying_real_logs_records_the_same_messages(sims, tmp_path):
    """Each real UBX/NMEA log is replayed byte for byte through its own fake
    port (6 receivers at once); the recording holds the same messages as the
    file, and the GNSS reader gets the same epochs from both."""
    sensors = []
    for i, log in enumerate(REAL_LOGS):
        name = f"gnss{i}"
        sims.gnss(name, source=str(GNSS_LOGS / log), rate_hz=25.0, loop=False)
        sensors.append(gnss_sensor(name, tmp_path / "dev" / name, configure=False, rate_hz=None))

    def during(rec):
        assert wait_for(lambda: all(d.done.is_set() for d in sims.devs.values()), 10.0)

    out = tmp_path / "rec"
    run_recorder(config(sensors), out, 0, sims=sims, during=during)
    for i, log in enumerate(REAL_LOGS):
        original = (GNSS_LOGS / log).read_bytes()
        bs = read_byte_stream(out, f"gnss{i}")
        assert bs.data == original, log
        assert not bs.problems and bs.unindexed_bytes == 0
        assert ubx_messages(bs.data) == ubx_messages(original), log
        direct = read_gnss(original)
        rows = bs.index
        recorded = read_gnss(bs.data, host_index=(rows[:, 1], rows[:, 0]))
        assert len(recorded.track) == len(direct.track), log
        assert np.array_equal(recorded.track.utc_ns, direct.track.utc_ns)
        assert np.allclose(recorded.track.lat, direct.track.lat, equal_nan=True)
        assert recorded.messages == direct.messages
        assert np.all(np.diff(recorded.track.host_time_ns) >= 0)


# ------------------------------------------------------------------ faults
def test_unplug_and_replug_reconnects_within_1s_without_losing_bytes(sims, tmp_path):
    gnss = sims.gnss()
    imu = sims.imu()
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path)])
    out = tmp_path / "rec"
    unplugged = {}

    def during(rec):
        time.sleep(1.0)
        for name, d in (("gnss", gnss), ("imu", imu)):
            d.dev.unplug()                   # the pty closes: the driver's reads fail (EIO)
        unplugged["t"] = time.time_ns()
        time.sleep(0.5)
        for d in (gnss, imu):
            d.dev.plug()                     # a new pty behind the same /dev path
        unplugged["back"] = time.time_ns()
        assert wait_for(lambda: all(rec.drivers[n].counters["reconnects"] for n in ("gnss", "imu")), 2.0)
        time.sleep(0.8)

    rec = run_recorder(cfg, out, 0, sims=sims, during=during)
    man = load_manifest(out)
    for name, d in (("gnss", gnss), ("imu", imu)):
        bs = read_byte_stream(out, name)
        assert bs.data == bytes(d.dev.sent), f"{name}: a byte sent was not recorded"
        assert not bs.problems
        ev = {e["event"]: e for e in man["sensors"][name]["events"]}
        assert "disconnected" in ev and "reconnected" in ev
        rc = ev["reconnected"]
        latency_s = (rc["back_ns"] - d.dev.plug_times_ns[-1]) / 1e9
        print(f"\n{name}: reconnected {latency_s * 1000:.0f} ms after the replug; "
              f"gap logged {rc['gap_s']} s; {len(bs.data)} bytes = all sent")
        assert latency_s < 1.0
        assert 0.4 < rc["gap_s"] < 1.5
        t = bs.host_time_ns
        assert np.all(np.diff(t) >= 0)
        assert np.max(np.diff(t)) >= 0.4e9          # the gap is in the host times too
    assert "reconnected" in (out / "capture.log").read_text()
    assert rec.drivers["gnss"].counters["reconnects"] == 1
    # the receiver lost its RAM configuration with the power: it is sent again
    assert any(e["event"] == "reconfigure sent" for e in man["sensors"]["gnss"]["events"])


def test_garbage_bytes_are_skipped_and_counted(sims, tmp_path):
    gnss = sims.gnss(garbage_every_s=0.15, garbage_bytes=37)
    imu = sims.imu(garbage_every_s=0.1, garbage_bytes=23)
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path)])
    out = tmp_path / "rec"
    rec = run_recorder(cfg, out, 2.0, sims=sims)
    g, i = rec.drivers["gnss"].counters, rec.drivers["imu"].counters
    print(f"\ngarbage injected/counted: gnss {gnss.garbage_injected}/{g['garbage_bytes']}, "
          f"imu {imu.garbage_injected}/{i['garbage_bytes']}")
    assert gnss.garbage_injected > 300 and imu.garbage_injected > 300
    assert g["garbage_bytes"] == gnss.garbage_injected
    assert i["garbage_bytes"] == imu.garbage_injected
    # stored as received (raw bytes are never edited) ...
    gb, ib = read_byte_stream(out, "gnss"), read_byte_stream(out, "imu")
    assert gb.data == bytes(gnss.dev.sent) and ib.data == bytes(imu.dev.sent)
    # ... and every message around the garbage is still there for import
    rows = gb.index
    track = read_gnss(gb.data, host_index=(rows[:, 1], rows[:, 0])).track
    assert len(track) == gnss.pvt_sent
    cols, rep = read_witmotion(ib.data, ib.index)
    assert len(cols["sample"]) == imu.samples_sent
    assert f"{imu.garbage_injected} bytes outside valid packets skipped" in " ".join(rep.notes)
    man = load_manifest(out)
    assert man["sensors"]["imu"]["status"]["garbage_bytes"] == imu.garbage_injected


def test_sigkill_of_the_recorder_loses_at_most_the_last_second(sims, tmp_path):
    gnss = sims.gnss()
    imu = sims.imu()
    frames = tmp_path / "frames"
    _image_folder(frames, 6)
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path),
                  {"name": "stereo", "type": "uvc", "device": str(frames), "fps": 15,
                   "split": "side_by_side"}], rotate_s=1.0)
    cfg_path = tmp_path / "capture.json"
    cfg_path.write_text(json.dumps(cfg))
    out = tmp_path / "rec"
    proc = subprocess.Popen(recorder_cmd(cfg_path, out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: (out / "recording.json").is_file() and
                        load_manifest(out)["capture"]["status"] == "recording", 20.0)
        time.sleep(3.5)
        proc.send_signal(signal.SIGKILL)
        t_kill = time.time_ns()
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.3)
    sims.quiesce()
    man = load_manifest(out)                       # the last-known-good manifest
    assert man["capture"]["status"] == "recording"
    report = check_recording(out)
    lost = {}
    for name, d in (("gnss", gnss), ("imu", imu)):
        bs = read_byte_stream(out, name)
        sent = bytes(d.dev.sent)
        assert sent.startswith(bs.data), f"{name}: recorded bytes differ from what was sent"
        assert not [p for p in bs.problems if "cut last line" not in p]
        assert np.all(np.diff(bs.host_time_ns) >= 0)
        assert len(bs.segments) >= 3                   # rotated every second
        listed = set(man["sensors"][name]["files"])
        assert set(bs.segments[:-1]) - listed <= set(bs.segments[-2:])   # found on disk
        rate = len(sent) / ((d.dev.unplug_times_ns[-1] if d.dev.unplug_times_ns else time.time_ns())
                            - d.dev.plug_times_ns[0]) * 1e9
        lost[name] = (len(sent) - len(bs.data)) / rate
        assert (t_kill - bs.host_time_ns[-1]) / 1e9 < 1.0
        assert report["sensors"][name]["monotonic"]
    cols = read_frame_index(out, "stereo")
    assert len(cols["frame"]) > 30
    assert all((out / "stereo" / f).is_file() for f in cols["left"])
    print(f"\nSIGKILL: lost {lost['gnss'] * 1000:.0f} ms of GNSS, {lost['imu'] * 1000:.0f} ms of "
          f"IMU bytes; {len(cols['frame'])} stereo frames readable")
    assert max(lost.values()) <= 1.0
    # the readers read it as it is, and recover() closes it
    gb = read_byte_stream(out, "gnss")
    assert len(read_gnss(gb.data, host_index=(gb.index[:, 1], gb.index[:, 0])).track) > 20
    assert recover(out)["recovered"]
    man = load_manifest(out)
    assert man["capture"]["status"] == "recovered"
    assert man["sensors"]["gnss"]["files"] == gb.segments


def _image_folder(folder, n, size=(640, 240), noise=False):
    import cv2
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    for k in range(n):
        img = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) if noise else \
            np.full((size[1], size[0], 3), (30 * k) % 255, np.uint8)
        if not noise:
            cv2.putText(img, f"{k}", (20, size[1] // 2), cv2.FONT_HERSHEY_SIMPLEX, 2, (0, 0, 255), 3)
        cv2.imwrite(str(folder / f"{k:04d}.png"), img)
    return folder


def _check_clean_stop(out, sims_by_name, reason_part):
    man = load_manifest(out)
    cap = man["capture"]
    assert cap["status"].startswith("stopped: ") and reason_part in cap["status"], cap["status"]
    for name, d in sims_by_name.items():
        bs = read_byte_stream(out, name)
        assert bytes(d.dev.sent).startswith(bs.data)
        assert not bs.problems, bs.problems
        assert bs.unindexed_bytes == 0
    return man


def test_full_disk_stops_the_recording_cleanly_fault_injection(sims, tmp_path):
    """An OSError(ENOSPC) injected into the IMU stream's writes after 30 kB."""
    gnss, imu = sims.gnss(), sims.imu()
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path)])
    written = {"imu": 0}

    def hook(path, n):
        if "imu/" in str(path) and not str(path).endswith(".csv"):
            written["imu"] += n
            if written["imu"] > 30000:
                raise OSError(28, "No space left on device")

    storage.set_fault_hook(hook)
    try:
        out = tmp_path / "rec"
        rec = Recorder(cfg, out, stdin_keys=False)
        rec.start()
        t0 = time.monotonic()
        rec.run(10.0)
        stopped_after = time.monotonic() - t0
        rec.stop()
    finally:
        storage.set_fault_hook(None)
    assert stopped_after < 5.0
    man = _check_clean_stop(out, {"gnss": gnss}, "disk full")
    assert "imu" in man["capture"]["stop_reason"]
    bs = read_byte_stream(out, "imu")
    assert not bs.problems and bytes(imu.dev.sent).startswith(bs.data)
    assert 25000 < len(bs.data) <= 30000
    assert not (out / ".capture-reserve").exists()


def _can_mount_tmpfs(path):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


def test_full_disk_stops_the_recording_cleanly_tmpfs(sims, tmp_path):
    """A real full file system: a 24 MB tmpfs filled by a camera storing
    ~0.9 MB frames at 15 fps, next to GNSS and IMU."""
    mnt = tmp_path / "small-disk"
    if not _can_mount_tmpfs(mnt):
        pytest.skip("cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN)")
    try:
        frames = _image_folder(tmp_path / "noise", 4, size=(640, 480), noise=True)
        gnss, imu = sims.gnss(), sims.imu()
        cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path),
                      {"name": "camera_uvc", "type": "uvc", "device": str(frames), "fps": 15,
                       "raw": True}])
        out = mnt / "rec"
        rec = Recorder(cfg, out, stdin_keys=False)
        rec.start()
        t0 = time.monotonic()
        rec.run(20.0)
        stopped_after = time.monotonic() - t0
        sims.quiesce()
        rec.stop()
        man = _check_clean_stop(out, {}, "disk full")
        print(f"\ntmpfs full after {stopped_after:.1f} s: {man['capture']['status']}")
        assert stopped_after < 10.0
        for name, d in (("gnss", gnss), ("imu", imu)):
            bs = read_byte_stream(out, name)
            assert bytes(d.dev.sent).startswith(bs.data) and not bs.problems
        cols = read_frame_index(out, "camera_uvc")
        assert len(cols["frame"]) >= 15
        for f in cols["file"]:
            assert (out / "camera_uvc" / f).stat().st_size > 0
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


# ------------------------------------------------------ control and keypad
def test_control_socket_keypad_rotation_and_fsync(sims, tmp_path, monkeypatch):
    gnss, imu = sims.gnss(), sims.imu()
    fifo = tmp_path / "keypad"
    os.mkfifo(fifo)
    sock = tmp_path / "ctl.sock"
    frames = _image_folder(tmp_path / "frames", 5)
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path),
                  {"name": "stereo", "type": "uvc", "device": str(frames), "fps": 15,
                   "split": "side_by_side"}],
                 control_socket=str(sock), rotate_s=0,
                 keypad={"device": str(fifo), "keys": {"1": "toggle gnss", "9": "stop"}})
    fsyncs = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(time.monotonic()), real_fsync(fd)))
    out = tmp_path / "rec"

    def during(rec):
        st = send_command(sock, "status")
        assert st["ok"] and st["status"]["sensors"]["imu"]["state"] == "recording"
        assert send_command(sock, "stop imu")["sensors"]["imu"] == "stopped by user"
        assert not rec.drivers["imu"].running
        time.sleep(0.3)
        assert send_command(sock, "start imu")["sensors"]["imu"] == "recording"
        assert send_command(sock, "toggle stereo")["sensors"]["stereo"] == "stopped by user"
        assert send_command(sock, "toggle stereo")["sensors"]["stereo"] == "recording"
        assert send_command(sock, "rotate")["ok"]
        time.sleep(0.5)
        assert not send_command(sock, "start nosuch")["ok"]
        with open(fifo, "w") as fh:          # the keypad
            fh.write("1")
        assert wait_for(lambda: not rec.drivers["gnss"].running, 2.0)
        man = load_manifest(out)             # the manifest after the rotation lists the new segments
        assert len(man["sensors"]["gnss"]["files"]) == 2
        with open(fifo, "w") as fh:
            fh.write("9")                    # "stop" the recording
        rec.run(5.0)
        assert rec.stop_reason.startswith("stop command (key 9)")

    t0 = time.monotonic()
    rec = run_recorder(cfg, out, 0, sims=sims, during=during)
    elapsed = time.monotonic() - t0
    man = load_manifest(out)
    assert man["capture"]["status"] == "complete"
    ev = [e["event"] for e in man["sensors"]["imu"]["events"]]
    assert ev.count("recording") == 2
    assert len(man["sensors"]["imu"]["files"]) == 3       # first run, restart, rotation
    bs = read_byte_stream(out, "imu")
    assert not bs.problems and np.all(np.diff(bs.host_time_ns) >= 0)
    # while recording nothing is lost; only what the device sent as the user stopped it
    sent = bytes(imu.dev.sent)
    first = (out / bs.segments[0]).read_bytes()
    rest = bs.data[len(first):]
    assert sent.startswith(first) and sent.endswith(rest)
    assert len(sent) - len(bs.data) <= 11000 * 0.1        # < 0.1 s of 200 Hz samples
    idx = read_frame_index(out, "stereo")
    assert list(idx["frame"]) == list(range(len(idx["frame"]))) and len(idx["frame"]) > 20
    assert all((out / "stereo" / f).is_file() for f in idx["right"])
    cmds = [e for e in man["capture"]["events"] if e["event"] == "command"]
    assert [c["source"] for c in cmds][-2:] == ["key 1", "key 9"]
    # fsync at least once a second while recording
    gaps = np.diff(sorted(fsyncs))
    assert len(fsyncs) >= 2 * elapsed
    busy = [t for t in sorted(fsyncs)]
    assert max(np.diff(busy)) < 1.0, max(np.diff(busy))
    assert gaps.size


# ------------------------------------------------------------ audio (fake)
class _FakeStream:
    """sounddevice.RawInputStream stand-in: 48 kHz stereo int16 blocks."""

    def __init__(self, samplerate, channels, dtype, blocksize, device, callback):
        self.rate, self.channels, self.block, self.cb = samplerate, channels, blocksize, callback
        self._stop = threading.Event()
        self.k = 0

    def start(self):
        def run():
            t = time.monotonic()
            while not self._stop.is_set():
                x = (np.arange(self.block) + self.k * self.block).astype(np.int16)
                self.cb(np.repeat(x, self.channels).tobytes(), self.block, None, 0)
                self.k += 1
                t += self.block / self.rate
                time.sleep(max(0, t - time.monotonic()))
        self._t = threading.Thread(target=run, daemon=True)
        self._t.start()

    def stop(self):
        self._stop.set()
        self._t.join()

    def close(self):
        pass


def test_wav_input_with_a_fake_sound_device(tmp_path, monkeypatch):
    import types
    from street2gis.capture.drivers import audio
    fake = types.SimpleNamespace(RawInputStream=_FakeStream, query_devices=lambda: [])
    monkeypatch.setattr(audio, "_sounddevice", lambda: fake)
    out = tmp_path / "rec"
    rec = run_recorder(config([{"name": "audio", "type": "wav", "block": 960}], rotate_s=0.6),
                       out, 1.5)
    blocks = rec.drivers["audio"].counters["units"]
    segs = sorted((out / "audio").glob("audio.*.wav"))
    assert len(segs) >= 2
    frames = 0
    for seg in segs:
        with wave.open(str(seg)) as w:
            assert w.getframerate() == 48000 and w.getnchannels() == 2
            frames += w.getnframes()
    assert frames == blocks * 960
    bs = read_byte_stream(out, "audio")
    assert not bs.problems and np.all(np.diff(bs.host_time_ns) >= 0)


# ------------------------------------------------- Processing and the CLI
def test_processing_algorithm_records_and_reports_rates(qgis_app, tmp_path):
    import processing
    from qgis.core import QgsProcessingContext, QgsProcessingFeedback

    class Feedback(QgsProcessingFeedback):
        texts = []

        def setProgressText(self, text):  # noqa: N802
            self.texts.append(text)

    cfg = {"recorder": {"control_socket": None, "min_free_mb": 0, "reserve_mb": 1},
           "simulate": {"gnss": {}, "imu": {}},
           "sensors": [gnss_sensor("gnss", "sim://gnss"), imu_sensor("imu", "sim://imu")]}
    cfg_path = tmp_path / "sim.json"
    cfg_path.write_text(json.dumps(cfg))
    fb = Feedback()
    res = processing.run("street2gis:capture", {"CONFIG": str(cfg_path), "DURATION": 3,
                                                "OUTPUT": str(tmp_path / "rec")},
                         context=QgsProcessingContext(), feedback=fb)
    man = json.loads(Path(res["MANIFEST"]).read_text())
    assert man["capture"]["status"] == "complete"
    assert set(man["sensors"]) == {"gnss", "imu"}
    rates = [t for t in fb.texts if "gnss" in t and "epochs/s" in t and "samples/s" in t]
    assert rates, fb.texts
    assert any("imu 2" in t or "imu 19" in t or "imu 20" in t for t in rates), rates


def test_readme_one_liner_demo_runs(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, str(ROOT / "capture"), "demo", "--duration", "3",
                        "--output", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "recording" in r.stdout and "gnss: recorded" in r.stdout
    assert load_manifest(out)["capture"]["status"] == "complete"
