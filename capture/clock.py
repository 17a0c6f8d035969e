"""The recording host's clock: integer nanoseconds, never going back.

Every stream is stamped with ``HostClock.now_ns()``: CLOCK_MONOTONIC plus the
offset to CLOCK_REALTIME measured once when the recorder starts. The stamps
are therefore Unix-epoch nanoseconds (``host_time_ns`` of
docs/recording-format.md) that stay monotonic even when NTP or the user steps
the wall clock during a ride; the manifest records the anchor.
"""
from __future__ import annotations

import time


class HostClock:
    def __init__(self):
        # the offset with the smallest bracket of a few tries (sub-microsecond)
        best = None
        for _ in range(5):
            m0 = time.monotonic_ns()
            r = time.time_ns()
            m1 = time.monotonic_ns()
            if best is None or m1 - m0 < best[0]:
                best = (m1 - m0, r - (m0 + m1) // 2)
        self.offset_ns = best[1]
        self.anchor_realtime_ns = time.monotonic_ns() + self.offset_ns

    def now_ns(self) -> int:
        return time.monotonic_ns() + self.offset_ns

    def describe(self) -> dict:
        return {"stamping": "CLOCK_MONOTONIC + offset to CLOCK_REALTIME at start",
                "clock": "CLOCK_REALTIME", "time_base": "host_time_ns",
                "monotonic_to_realtime_offset_ns": int(self.offset_ns)}
