"""Multi-frame queries of the ground path: the ground projections of a frame's
neighbours in a time-ordered session, placed where the dead-reckoned walk
puts them relative to the frame, pooled into one query square around the
frame's camera.

Why: one frame sees the ground ahead of the camera only (a 90-degree wedge,
the back half of the square empty, parked and passing vehicles hiding parts
of it), and the wrong answers of the single-frame match are whole wrong
places that look alike over that wedge. The frames before it saw the ground
the camera has just passed, the frames after it what the vehicles hid: the
pooled square holds about twice the seen ground, a longer stretch of the
street, and matches the map by the same masked NCC (``ground_search``). The
projections are made once per frame and pooled on one canvas along the walk
as a sliding window (``SlidingPool``: a frame is added when it enters a
square's window and taken away when it leaves, two additions per frame
whatever the number pooled); the verification's FFTs grow with the seen
square's bounding box, about a full square instead of a half.

The walk: the frames' own headings and the rig's speed (the session's GNSS
track: course and speed over ground, never its position) integrated in time
(``smoothing.heading_walk`` scaled by the speed). Over the few seconds pooled
its error is small against the 1 m cells of the verification.
"""
from __future__ import annotations

import numpy as np

from .smoothing import filled_headings

# Chosen on the three tuning worlds as frames (docs/street2sat.md; 0/0, 8/2, 14/4, 20/4, 28/6 frames tried:
# pooled single-frame mean 16.2 / 9.8 / 7.3 / 5.5 / 4.7 m, smoothed 5.6 / 5.2 / 5.1 / 4.0 / 3.6 m); 28 / 6
# frames at the simulator's 2 frames a second and 4.5 m/s are the lengths of walk below, which is what
# the square needs whatever a rig's frame rate and speed: the farthest frames still see its back.
STITCH_BACK_M = 63.0     # walk before the query frame whose frames are pooled into its square (m)
STITCH_AHEAD_M = 13.5    # walk after it (m)
MAX_POOLED = 120         # frames at most on each side: a standstill covers no walk
MAX_GAP_S = 2.0     # a longer gap between two frames ends the pooling there (the walk is unknown across it)
MAX_CANVAS_PX = 2500   # SlidingPool's canvas side at most (longer walks: each square pooled on its own)


def walk_positions(time_ns, heading_deg, speed_mps):
    """(N, 2) dead-reckoned positions (m, east and north, from the first frame) of frames at
    ``time_ns`` along their headings at their speeds; None when the headings or the speeds of
    fewer than half the frames, or the frames' times, are unknown."""
    t = np.asarray(time_ns, float) / 1e9
    n = len(t)
    if n < 2 or not np.all(t > 0) or np.any(np.diff(t) < 0):
        return None
    heading = filled_headings(heading_deg)
    v = np.asarray(speed_mps, float) if speed_mps is not None else np.full(n, np.nan)
    known = np.isfinite(v)
    if heading is None or known.sum() < max(2, n / 2):
        return None
    i = np.arange(n)
    v = np.interp(i, i[known], v[known])
    h = np.radians(heading)
    dt = np.diff(t, prepend=t[0])
    # each step along the mean of the headings and the speeds at its two ends
    mid = np.arctan2(np.sin(h) + np.sin(np.roll(h, 1)), np.cos(h) + np.cos(np.roll(h, 1)))
    mid[0] = h[0]
    step = dt * (v + np.roll(v, 1)) / 2
    return np.column_stack([np.cumsum(step * np.sin(mid)), np.cumsum(step * np.cos(mid))])


def walked_m(walk):
    """Distance along the walk (N, 2 m) from its first frame to each frame (m)."""
    w = np.asarray(walk, float)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(w, axis=0).T))])


def neighbours(i, time_ns, usable, walked, back_m=None, ahead_m=None):
    """Indices of the frames pooled into frame i's square: the usable frames within ``back_m``
    of walk before it and ``ahead_m`` after it (``walked``: distance along the walk of each
    frame), at most MAX_POOLED on each side, none across a gap longer than MAX_GAP_S; i first."""
    back_m = STITCH_BACK_M if back_m is None else back_m
    ahead_m = STITCH_AHEAD_M if ahead_m is None else ahead_m
    t = np.asarray(time_ns, float) / 1e9
    out = [i]
    for direction, reach in ((-1, back_m), (1, ahead_m)):
        j, last, taken = i + direction, i, 0
        while (0 <= j < len(t) and taken < MAX_POOLED and abs(walked[j] - walked[i]) <= reach
               and abs(t[j] - t[last]) <= MAX_GAP_S):
            if usable[j]:
                out.append(j)
                taken += 1
                last = j
            j += direction
    return out


def pooled(projections, offsets_m, res):
    """One north-up square from ``projections`` ((rgb (3, n, n), seen (n, n)) of frames whose cameras
    lie ``offsets_m`` (K, 2: east, north metres) from the square's centre camera, the first being
    the centre frame itself): the mean of the features of the frames that saw each cell, and
    whether any did. Parts of a frame's square that fall outside the centre square are cut."""
    rgb0, seen0 = projections[0]
    n = seen0.shape[0]
    acc = np.zeros((3, n, n), np.float32)
    cnt = np.zeros((n, n), np.float32)
    for (rgb, seen), (dx, dy) in zip(projections, offsets_m):
        dc, dr = int(round(dx / res)), int(round(-dy / res))
        if abs(dc) >= n or abs(dr) >= n:
            continue
        # the frame's cell (r, c) lands on (r + dr, c + dc) of the centre square
        src_r, dst_r = slice(max(0, -dr), min(n, n - dr)), slice(max(0, dr), min(n, n + dr))
        src_c, dst_c = slice(max(0, -dc), min(n, n - dc)), slice(max(0, dc), min(n, n + dc))
        m = seen[src_r, src_c].astype(np.float32)
        acc[:, dst_r, dst_c] += rgb[:, src_r, src_c] * m
        cnt[dst_r, dst_c] += m
    return (acc / np.maximum(cnt, 1e-6)).astype(np.float32), cnt > 0


class SlidingPool:
    """The pooled squares (``pooled``) of a session's frames, pooled on one north-up canvas along the
    dead-reckoned walk ``walk`` (N, 2 m): frame j's projection (``project(j)`` -> (rgb, seen), made once,
    the first time a square needs it, and dropped once the window has passed it) lies at its walk position, each square is the canvas around its
    frame after the frames of its window (``neighbours``) were added and the others taken away. Within
    half a cell of ``pooled`` (positions rounded on the canvas, not relative to the centre frame);
    walks longer than MAX_CANVAS_PX pool each square on its own."""

    def __init__(self, walk, n_px, res, project, time_ns, usable, back_m=None, ahead_m=None):
        self.walk, self.n, self.res, self.project = np.asarray(walk, float), int(n_px), float(res), project
        self.time_ns, self.usable, self.back_m, self.ahead_m = time_ns, usable, back_m, ahead_m
        self.walked = walked_m(self.walk)
        self.premultiplied, self.inside = {}, set()
        col = np.round(self.walk[:, 0] / res).astype(int)
        row = np.round(-self.walk[:, 1] / res).astype(int)
        self.rc = np.column_stack([row - row.min(), col - col.min()])   # top-left of each frame's square
        h, w = self.rc.max(0) + self.n
        self.canvas = np.zeros((4, h, w), np.float32) if max(h, w) <= MAX_CANVAS_PX else None
        self.projections = {}

    def _projection(self, j):
        if j not in self.projections:
            self.projections[j] = self.project(j)
        return self.projections[j]

    def _add(self, j, sign):
        if j not in self.premultiplied:
            rgb, seen = self._projection(j)
            m = seen.astype(np.float32)
            self.premultiplied[j] = np.concatenate([rgb * m, m[None]])
        r, c = self.rc[j]
        self.canvas[:, r:r + self.n, c:c + self.n] += sign * self.premultiplied[j]

    def _forget_before(self, first):
        """Drop the projections of frames behind the window: a session's squares come in time order, so
        no later square wants them (made again if one does); keeping them all would grow with the ride."""
        for cache in (self.projections, self.premultiplied):
            for j in [j for j in cache if j < first and j not in self.inside]:
                del cache[j]

    def square(self, i):
        """(rgb (3, n, n), seen (n, n)) of frame i's pooled square."""
        near = neighbours(i, self.time_ns, self.usable, self.walked, self.back_m, self.ahead_m)
        want = set(near)
        if self.canvas is None:
            self._forget_before(min(want))
            return pooled([self._projection(j) for j in near], self.walk[near] - self.walk[i], self.res)
        for j in self.inside - want:
            self._add(j, -1.0)
        self.inside &= want
        self._forget_before(min(want))
        for j in want - self.inside:
            self._add(j, 1.0)
        self.inside = want
        r, c = self.rc[i]
        acc = self.canvas[:, r:r + self.n, c:c + self.n]
        # cells no frame of the window saw hold rounding residue (~1e-7) of frames taken away: the
        # masked NCC reads a template only where it is seen
        return acc[:3] / np.maximum(acc[3], 1.0), acc[3] > 0.5
