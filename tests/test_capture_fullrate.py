"""Capture at full rates for 60 s (issue 6, first "Must show"): GNSS 10 Hz,
IMU 200 Hz, LiDAR 10 Hz (Ouster UDP replay on loopback), stereo camera
15 fps from an image folder. The recorder runs as its own process (the CLI
users run); the GNSS, IMU and LiDAR devices are simulated in this one.
Re-reading the recording with the project's readers (algorithms/io) gives
exactly the samples sent, with monotonic host times."""
import json
import socket
import subprocess
import time
import zlib

import cv2
import numpy as np
import pytest

from .conftest import SHARED_DATA
from .test_capture import (Sims, _image_folder, config, gnss_sensor, imu_sensor,
                           recorder_cmd, wait_for)

from street2gis.algorithms.io.gnss import read_gnss
from street2gis.algorithms.io.recording_reader import read_witmotion
from street2gis.capture.control import send_command
from street2gis.capture.readback import load_manifest, read_byte_stream, read_frame_index

DURATION_S = 60.0
LIDAR = SHARED_DATA / "lidar" if SHARED_DATA else None


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        return s.getsockname()[1]


def _port_taken(port):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


@pytest.mark.skipif(LIDAR is None, reason="../shared/data/real (the Ouster pcap) not available")
def test_60s_at_full_rates_zero_loss_and_monotonic_host_times(tmp_path):
    pytest.importorskip("ouster.sdk")
    from ouster.sdk import pcap as opcap
    from street2gis.algorithms.io.ouster import read_ouster_pcap
    from street2gis.capture.sim.ouster import OusterReplay

    sims = Sims(tmp_path)
    gnss = sims.gnss()                      # 1 Hz at power-on; CFG-VALSET sets 10 Hz
    imu = sims.imu()                        # 10 Hz factory rate; FF AA RRATE sets 200 Hz
    meta = LIDAR / "OS-1-32-G_v2.1.1_1024x10.json"
    lidar = OusterReplay(LIDAR / "OS-1-32-G_v2.1.1_1024x10.pcap", meta)
    port = _free_udp_port()
    frames_dir = _image_folder(tmp_path / "zed", 30)       # side-by-side 640 x 240
    sock = tmp_path / "ctl.sock"
    cfg = config([gnss_sensor("gnss", gnss.path), imu_sensor("imu", imu.path),
                  {"name": "lidar", "type": "ouster", "metadata": str(meta), "lidar_port": port,
                   "imu_port": 0, "check_s": 10},
                  {"name": "stereo", "type": "uvc", "device": str(frames_dir), "fps": 15,
                   "split": "side_by_side", "image_format": "png"}],
                 rotate_s=20, control_socket=str(sock), check_s=5)
    cfg_path = tmp_path / "capture.json"
    cfg_path.write_text(json.dumps(cfg))
    out = tmp_path / "rec"
    proc = subprocess.Popen(recorder_cmd(cfg_path, out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # the sensor streams from the moment the recorder listens on its port
        assert wait_for(lambda: _port_taken(port), 20.0, 0.005), "the recorder never bound the lidar port"
        lidar.send_to(("127.0.0.1", port))
        assert wait_for(lambda: (out / "recording.json").is_file() and
                        load_manifest(out)["capture"]["status"] == "recording", 20.0)
        t_start = time.monotonic()
        time.sleep(DURATION_S)
        sims.quiesce()                      # the devices stop; the recorder reads the rest
        lidar.quiesce()
        time.sleep(0.3)
        assert send_command(sock, "stop")["ok"]
        stdout, stderr = proc.communicate(timeout=60)
        recorded_s = time.monotonic() - t_start
    finally:
        if proc.poll() is None:
            proc.kill()
        sims.stop()
        lidar.stop()
    assert proc.returncode == 0, stderr[-3000:]
    # the devices never had to drop a byte because nobody was reading (a full pty)
    assert gnss.dev.overruns == 0 and imu.dev.overruns == 0 and lidar.stats()["errors"] == 0
    man = load_manifest(out)
    assert man["capture"]["status"] == "complete"
    st = {n: e["status"] for n, e in man["sensors"].items()}
    figures = {}

    # GNSS: the receiver's bytes, all of them; every NAV-PVT epoch through the importer's reader
    bs = read_byte_stream(out, "gnss")
    assert not bs.problems and bs.unindexed_bytes == 0 and len(bs.segments) >= 3
    assert bs.data == bytes(gnss.dev.sent)
    track = read_gnss(bs.data, host_index=(bs.index[:, 1], bs.index[:, 0])).track
    assert track.message == "NAV-PVT"
    assert len(track) == gnss.pvt_sent
    assert np.all(np.diff(track.host_time_ns) >= 0) and np.all(np.diff(bs.host_time_ns) >= 0)
    ten_hz = np.diff(track.utc_ns) == 100_000_000
    assert ten_hz.sum() >= DURATION_S * 10 - 5
    figures["gnss"] = (gnss.pvt_sent, len(track), st["gnss"]["mean_rate_hz"])

    # IMU: WitMotion packets, every sample through the importer's reader
    bs = read_byte_stream(out, "imu")
    assert not bs.problems and bs.unindexed_bytes == 0
    assert bs.data == bytes(imu.dev.sent)
    cols, rep = read_witmotion(bs.data, bs.index)
    assert len(cols["sample"]) == imu.samples_sent >= DURATION_S * 200 * 0.97
    assert rep.n_dropped == 0
    assert np.all(np.diff(cols["host_time_ns"]) >= 0) and np.all(cols["host_time_ns"] > 0)
    figures["imu"] = (imu.samples_sent, len(cols["sample"]), st["imu"]["mean_rate_hz"])

    # LiDAR: every UDP packet in the pcap segments (ouster-sdk), every frame in the scan index
    bs = read_byte_stream(out, "lidar")
    assert not bs.problems and len(bs.segments) >= 3
    n_packets, crc, frame_ids, columns = 0, 0, [], 0
    for seg in bs.segments:
        for _, pkt in opcap.PcapPacketSource(str(out / seg), meta=[str(out / "lidar/metadata.json")]):
            n_packets += 1
            crc = zlib.crc32(bytes(pkt.buf), crc)
        r = read_ouster_pcap(out / seg, out / "lidar/metadata.json")
        columns += sum(s.valid_columns for s in r.scans)
        frame_ids += [s.frame_id for s in r.scans]
    sent = lidar.stats()
    assert n_packets == sent["packets_sent"] and crc == sent["crc32"]
    assert columns == sent["frames_sent"] * 1024           # split frames count their parts
    scans = read_frame_index(out, "lidar")
    assert len(scans["scan"]) == sent["frames_sent"] >= DURATION_S * 10 - 5
    assert np.all(scans["packets"] == 64)
    assert np.all(np.diff(scans["host_time_ns"]) > 0)
    figures["lidar"] = (sent["frames_sent"], len(scans["scan"]), st["lidar"]["mean_rate_hz"])

    # stereo: every frame produced by the camera, pixel for pixel, left and right
    src = st["stereo"]["source"]
    assert src["dropped"] == 0
    idx = read_frame_index(out, "stereo")
    n = len(idx["frame"])
    assert n == src["produced"] >= DURATION_S * 15 - 5
    assert np.all(np.diff(idx["host_time_ns"]) > 0)
    images = [cv2.imread(str(p)) for p in sorted(frames_dir.iterdir())]
    for k in range(0, n, 7):
        left = cv2.imread(str(out / "stereo" / idx["left"][k]))
        right = cv2.imread(str(out / "stereo" / idx["right"][k]))
        want = images[k % len(images)]
        assert np.array_equal(np.hstack([left, right]), want), k
    figures["stereo"] = (src["produced"], n, st["stereo"]["mean_rate_hz"])

    # and the importer, reading the recording folder as it is, gets every sample
    from street2gis.algorithms.io.recording_reader import import_recording
    result = import_recording(out, tmp_path / "session.gpkg", check_images=False)
    assert result.counts["trajectory"] == gnss.pvt_sent
    assert result.counts["imu"] == imu.samples_sent
    assert result.counts["frames_stereo"] == n

    for name, (sent_n, got, rate) in figures.items():
        print(f"\n{name}: sent {sent_n}, recorded {got}, lost {sent_n - got}, mean {rate} /s")
    print(f"recorded {recorded_s:.1f} s")
