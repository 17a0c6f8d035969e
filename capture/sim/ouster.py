"""A simulated Ouster sensor: UDP replay of a pcap on loopback, through
ouster-sdk (``PcapPacketSource`` reads it, ``PacketFormat.set_frame_id`` /
``set_col_timestamp`` renumber the frames). The recording's frames are sent
again and again at the sensor's frame rate (10 Hz for ``1024x10``), each
with a new frame id and the simulator's clock in the column timestamps, so
a one-frame pcap makes any length of live stream."""
from __future__ import annotations

import socket
import threading
import time
import zlib

from ...algorithms.progress import UserError


def _sdk():
    try:
        from ouster.sdk import core, pcap
    except ImportError:
        raise UserError("The simulated Ouster sensor needs the Python package ouster-sdk "
                        "(pip install ouster-sdk).") from None
    return core, pcap


class OusterReplay:
    def __init__(self, pcap_path, metadata, fps=None, loop=True, bursts_per_frame=8):
        core, pcap = _sdk()
        self.core = core
        self.metadata = str(metadata)
        src = pcap.PcapPacketSource(str(pcap_path), meta=[self.metadata])
        self.info = src.sensor_info[0]
        self.pf = core.PacketFormat(self.info)
        frames, last = [], None
        for _, pkt in src:
            if not isinstance(pkt, core.LidarPacket):
                continue
            fid = self.pf.frame_id(pkt.buf)
            if fid != last:
                frames.append([])
                last = fid
            frames[-1].append(bytes(pkt.buf))
        src.close()
        if not frames:
            raise UserError(f"{pcap_path}: no lidar packets for this metadata.")
        self.frames = frames
        mode = str(self.info.config.lidar_mode)       # e.g. "1024x10"
        self.fps = float(fps or (mode.split("x")[-1] if "x" in mode else 10))
        self.columns = int(self.info.format.columns_per_frame)
        self.loop = loop
        self.bursts = max(1, int(bursts_per_frame))
        self.dest = None
        self.frames_sent = 0
        self.packets_sent = 0
        self.bytes_sent = 0
        self.crc = 0
        self.errors = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    # the driver calls this once it listens
    def send_to(self, addr):
        self.dest = (str(addr[0]), int(addr[1]))
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim-ouster", daemon=True)
            self._thread.start()

    def start(self):
        return self

    def _packet(self, raw, fid, t_ns):
        pkt = self.core.LidarPacket(self.pf)
        pkt.buf[:] = memoryview(raw)
        self.pf.set_frame_id(pkt, fid)
        cpp = self.pf.columns_per_packet
        col_ns = int(1e9 / self.fps / self.columns)
        for c in range(cpp):
            self.pf.set_col_timestamp(pkt, c, t_ns + c * col_ns)
        return bytes(pkt.buf)

    def _run(self):
        period = 1.0 / self.fps
        max_fid = int(getattr(self.pf, "max_frame_id", 65535))
        t_next = time.monotonic()
        k = 0
        while not self._stop.is_set():
            frame = self.frames[k % len(self.frames)]
            fid = k % (max_fid + 1)
            t_ns = time.time_ns()
            per = -(-len(frame) // self.bursts)
            for b in range(self.bursts):
                burst = frame[b * per:(b + 1) * per]
                if not burst:
                    break
                target = t_next + b * period / self.bursts
                dt = target - time.monotonic()
                if dt > 0:
                    time.sleep(dt)
                cpp = self.pf.columns_per_packet
                for j, raw in enumerate(burst):
                    col0 = (b * per + j) * cpp
                    data = self._packet(raw, fid, t_ns + int(col0 * 1e9 / self.fps / self.columns))
                    try:
                        self._sock.sendto(data, self.dest)
                    except OSError:
                        self.errors += 1
                        continue
                    self.packets_sent += 1
                    self.bytes_sent += len(data)
                    self.crc = zlib.crc32(data, self.crc)
            self.frames_sent += 1
            k += 1
            t_next += period
            if not self.loop and k >= len(self.frames):
                self.done.set()
                return
            dt = t_next - time.monotonic()
            if dt > 0:
                self._stop.wait(dt)

    def quiesce(self, timeout=1.0):
        """Stop after the frame being sent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout + 0.5)

    def stop(self):
        self.quiesce()
        self._sock.close()

    def stats(self) -> dict:
        return {"frames_sent": self.frames_sent, "packets_sent": self.packets_sent,
                "bytes_sent": self.bytes_sent, "crc32": self.crc, "errors": self.errors}
