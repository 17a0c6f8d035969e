"""Ouster OS0/OS1/OS2 over UDP, through ouster-sdk.

The sensor's metadata comes from a file (``metadata``) or from the sensor's
HTTP API (``ouster.sdk.sensor.SensorHttp``); with ``configure`` the driver
also sets the lidar mode and the UDP destination (``ouster.sdk.sensor
.set_config``). Every UDP datagram received on the lidar and IMU ports is
stored as is in a nanosecond pcap (``NAME/NAME.NNNN.pcap``, its record time =
host receive time, plus a host-time index) beside ``NAME/metadata.json``:
``ouster.sdk.pcap.PcapPacketSource(pcap, meta=[metadata.json])`` reads it
back. Live status (frames/s, packets, wrong-size packets) uses the SDK's
``PacketFormat``.
"""
from __future__ import annotations

import errno
import json
import select
import socket
import time

import numpy as np

from .base import ConfigError, Driver
from ..storage import (ByteStreamWriter, CsvAppender, pcap_global_header, pcap_udp_record,
                       write_json_atomic)

LIDAR_MODES = ("512x10", "512x20", "1024x10", "1024x20", "2048x10", "4096x5")
SCAN_FIELDS = ("scan", "host_time_ns", "sensor_time_ns", "file", "frame_id", "packets")


class PcapStreamWriter(ByteStreamWriter):
    """The pcap segments plus ``NAME/index.csv``: one row per scan (frame)
    when it is complete — host receive time of its first packet, the sensor
    timestamp of its first column, the pcap segment it starts in."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.scans = None

    def add_scan(self, row):
        if self.scans is None:
            self.scans = CsvAppender(self.root, f"{self.folder}/index.csv", SCAN_FIELDS)
        self.scans.append(row)

    def sync(self):
        super().sync()
        if self.scans is not None:
            self.scans.sync()

    def close(self):
        super().close()
        if self.scans is not None:
            self.scans.close()
            self.scans = None

    def files(self):
        return ([f"{self.folder}/index.csv"] if self.scans is not None or
                (self.root / self.folder / "index.csv").exists() else []) + super().files()

SDK_MISSING = ("the Ouster driver needs the Python package ouster-sdk "
               "(pip install ouster-sdk; see docs/capture.md).")


def _sdk():
    try:
        import ouster.sdk.core as core
    except ImportError:
        return None
    return core


class OusterDriver(Driver):
    TYPE = "ouster"
    UNIT = "frames"
    MODEL = "Ouster"
    DEFAULTS = {"hostname": None,      # sensor hostname / IP, or sim://NAME
                "lidar_port": 7502, "imu_port": 7503,
                "bind": "0.0.0.0",     # local address the UDP ports are bound to
                "metadata": None,      # metadata JSON file; null: ask the sensor (HTTP)
                "configure": False,    # set lidar_mode / udp_dest on the sensor
                "lidar_mode": None,    # e.g. "1024x10"
                "udp_dest": None,      # this host's address as the sensor sees it
                "rcvbuf_mb": 64,       # UDP receive buffer (needs root or net.core.rmem_max)
                "stall_s": 0.5,        # no packet for this long: log a gap
                "http_timeout_s": 5,
                "check_s": None}

    @classmethod
    def validate(cls, name, opts):
        if opts.get("lidar_mode") and opts["lidar_mode"] not in LIDAR_MODES:
            raise ConfigError(f"sensor {name}: lidar_mode {opts['lidar_mode']!r} is not one of "
                              f"{', '.join(LIDAR_MODES)}.")
        if not opts.get("hostname") and not opts.get("metadata"):
            raise ConfigError(f"sensor {name}: give \"hostname\" (the sensor) or \"metadata\" "
                              f"(its metadata JSON file).")

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self.socks = []
        self.pf = None
        self.packets = 0
        self.imu_packets = 0
        self.wrong_size = 0
        self._frame = None
        self._scan = None
        self.sensor_info = None

    def make_writer(self):
        r = self.ctx.recorder
        return PcapStreamWriter(self.ctx.root, self.name, self.name, ".pcap", r["rotate_s"],
                                int(r["rotate_mb"] * (1 << 20)),
                                header=lambda t: pcap_global_header(), on_rotate=self.ctx.on_rotate)

    # ------------------------------------------------------------------ setup
    def _metadata_text(self, endpoint):
        meta = self.opt["metadata"] or (getattr(endpoint, "metadata", None))
        if meta:
            path = self.ctx.config.resolve_path(meta)
            if not path.is_file():
                raise ConfigError(f"{self.name}: metadata file {path} does not exist.")
            return path.read_text()
        host = str(self.opt["hostname"])
        try:
            from ouster.sdk.sensor import SensorHttp
            http = SensorHttp.create(host, int(self.opt["http_timeout_s"]))
            return http.metadata()
        except Exception as err:
            raise ConfigError(f"{self.name}: cannot read the metadata of the Ouster sensor at "
                              f"{host} over HTTP ({err}): is it powered, on this network and "
                              f"is the hostname right? Or give \"metadata\": a JSON file.") from None

    def _configure_sensor(self, host):
        try:
            from ouster.sdk import core
            from ouster.sdk.sensor import get_config, set_config
            cfg = get_config(host)
            if self.opt["lidar_mode"]:
                cfg.lidar_mode = getattr(core.LidarMode, "_" + self.opt["lidar_mode"])
            if self.opt["udp_dest"]:
                cfg.udp_dest = self.opt["udp_dest"]
            cfg.udp_port_lidar = int(self.opt["lidar_port"])
            cfg.udp_port_imu = int(self.opt["imu_port"])
            cfg.operating_mode = core.OperatingMode.NORMAL
            set_config(host, cfg, persist=False, udp_dest_auto=not self.opt["udp_dest"])
            self.event("configured", lidar_mode=self.opt["lidar_mode"])
        except Exception as err:
            raise ConfigError(f"{self.name}: configuring the Ouster sensor at {host} failed: "
                              f"{err}") from None

    def _bind(self, port):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        want = int(float(self.opt["rcvbuf_mb"]) * (1 << 20))
        for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, want)
                break
            except OSError:
                continue
        try:
            s.bind((self.opt["bind"], int(port)))
        except OSError as err:
            s.close()
            if err.errno == errno.EADDRINUSE:
                raise ConfigError(f"{self.name}: UDP port {port} is already in use (another "
                                  f"recorder or Ouster viewer running?).") from None
            raise ConfigError(f"{self.name}: cannot listen on UDP {self.opt['bind']}:{port}: "
                              f"{err}") from None
        s.setblocking(False)
        return s

    def setup(self):
        core = _sdk()
        if core is None:
            raise ConfigError(f"{self.name}: {SDK_MISSING}")
        endpoint = self.ctx.resolve(self.opt["hostname"]) if self.opt["hostname"] else None
        host = endpoint if isinstance(endpoint, str) else None
        if self.opt["configure"] and host:
            self._configure_sensor(host)
        text = self._metadata_text(endpoint)
        try:
            self.sensor_info = core.SensorInfo(text)
            self.pf = core.PacketFormat(self.sensor_info)
        except Exception as err:
            raise ConfigError(f"{self.name}: the Ouster metadata cannot be parsed: {err}") from None
        meta = json.loads(text)
        (self.ctx.root / self.name).mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.ctx.root / self.name / "metadata.json", meta)
        info = self.sensor_info
        self.info.update({"model": f"Ouster {info.prod_line}", "serial": str(info.sn),
                          "firmware": info.fw_rev, "lidar_mode": str(info.config.lidar_mode),
                          "beams": int(info.format.pixels_per_column),
                          "columns": int(info.format.columns_per_frame),
                          "rate_hz": float(info.format.fps) if hasattr(info.format, "fps") else None,
                          "format": "pcap", "metadata": f"{self.name}/metadata.json"})
        self.socks = [self._bind(self.opt["lidar_port"])]
        self.lidar_port = self.socks[0].getsockname()[1]
        if self.opt["imu_port"]:
            self.socks.append(self._bind(self.opt["imu_port"]))
        self.info["lidar_port"] = self.lidar_port
        if endpoint is not None and not isinstance(endpoint, str):
            endpoint.send_to(("127.0.0.1", self.lidar_port))   # a simulated sensor
        wait = self.check_s()
        deadline = time.monotonic() + wait
        while self.packets == 0 and time.monotonic() < deadline and not self.stopping:
            self._poll(0.05)
        if self.packets == 0 and not self.stopping:
            what = (f"{self.wrong_size} packets of the wrong size (the metadata's lidar profile "
                    f"expects {self.pf.lidar_packet_size} bytes: wrong metadata?)"
                    if self.wrong_size else "no UDP packets")
            raise ConfigError(
                f"{self.name}: {what} on UDP port {self.lidar_port} in {wait:g} s: is the sensor "
                f"running and is its udp_dest this host (set \"configure\": true and "
                f"\"udp_dest\", or use the sensor's web page)?")

    # ------------------------------------------------------------------ loop
    def _poll(self, timeout):
        r, _, _ = select.select(self.socks, [], [], timeout)
        for s in r:
            local = s.getsockname()
            while True:
                try:
                    payload, src = s.recvfrom(65535)
                except BlockingIOError:
                    break
                t = self.clock.now_ns()
                self.record(pcap_udp_record(payload, t, src, ("127.0.0.1" if local[0] == "0.0.0.0"
                                                              else local[0], local[1])), t)
                self._status(payload, s is self.socks[0])
        return bool(r)

    def _status(self, payload, lidar):
        if not lidar:
            self.imu_packets += 1
            return
        if len(payload) != self.pf.lidar_packet_size:
            self.wrong_size += 1
            self.counters["garbage_bytes"] += len(payload)
            return
        self.packets += 1
        fid = int(self.pf.frame_id(np.frombuffer(payload, np.uint8)))
        if fid != self._frame:
            self._end_scan()
            self._frame = fid
            h = int(self.pf.packet_header_size)      # every profile: column header starts
            ts = int.from_bytes(payload[h:h + 8], "little")   # with the 64-bit timestamp
            seg = self.writer.files()[-1].rsplit("/", 1)[-1]
            self._scan = [self.counters["units"], self.last_data_ns, ts, seg, fid, 0]
            self.counters["units"] += 1
        self._scan[5] += 1

    def _end_scan(self):
        if self._scan is not None:
            self.writer.add_scan(self._scan)
            self._scan = None

    def loop(self):
        stall = float(self.opt["stall_s"] or 0) * 1e9
        gap_from = None
        while not self.stopping:
            got = self._poll(0.05)
            now = self.clock.now_ns()
            if got and gap_from is not None:
                self.event("gap", t0_ns=gap_from, t1_ns=now, gap_s=round((now - gap_from) / 1e9, 3),
                           reason="no UDP packets")
                gap_from = None
            elif not got and stall and gap_from is None and self.last_data_ns is not None \
                    and now - self.last_data_ns > stall:
                gap_from = self.last_data_ns

    def teardown(self):
        try:
            while self.socks and self._poll(0.0):   # what the sockets still hold
                pass
            self._end_scan()
        finally:
            self._close_socks()

    def _close_socks(self):
        for s in self.socks:
            s.close()
        self.socks = []

    def extra_status(self):
        return {"packets": self.packets, "imu_packets": self.imu_packets,
                "wrong_size_packets": self.wrong_size}
