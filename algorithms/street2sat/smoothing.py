"""Sequence smoothing of the improved method along the route: Viterbi over
the best candidates of each frame with a motion model (a speed limit between
frames), where a frame whose candidates all miss can be skipped and its
position interpolated in time between the frames the path kept."""
from __future__ import annotations

import numpy as np


def viterbi(cands, time_ns, opt, heading_deg=None):
    """Best candidate index per frame (``cands``: a ``candidates.Candidates`` per
    frame), -1 where the path coasts. ``opt``: the ``localize.Options``. Emissions score /
    smooth_temperature; transitions free up to max_speed * dt, Gaussian beyond (sigma
    3 m), floored at jump_log_prob. A frame whose candidates all miss the true place
    (the shortlist of ``ground_search`` can miss it) would force a jump or a wrong
    track, so every frame also offers "coast" states: the previous frame's best
    states carried over with their position and time and the emission coast_score,
    so the path skips the frame and the speed limit counts from the carried time.

    With every frame's ``heading_deg`` and ``opt.lateral_sigma_m`` > 0 the motion model
    also uses the route's shape: between a state and a frame the rig moves along the walk
    integrated from the headings in between (``heading_walk``), forward and at most
    max_speed * dt; a step sideways of it costs a Gaussian of sigma lateral_sigma_m, a step
    backwards or too far the Gaussian of sigma 3 m; both floored at jump_log_prob. (The
    speed limit alone lets a wrong track drift across to the right one at 5 m/s.)"""
    if not cands:
        return []
    t = np.asarray(time_ns, float) / 1e9
    if not np.all(t > 0):
        t = np.arange(len(cands), dtype=float)
    heading = filled_headings(heading_deg) if getattr(opt, "lateral_sigma_m", 0) > 0 else None
    walk = None if heading is None else heading_walk(t, heading)
    s, x, y = cands[0].score, cands[0].x, cands[0].y
    # the states of the current frame: position, time of their frame, candidate (-1: coasting), score
    ts, ref, delta = np.full(len(s), t[0]), np.arange(len(s)), s / opt.smooth_temperature
    steps = [(ref, None)]
    for k in range(1, len(cands)):
        s, cx, cy = cands[k].score, cands[k].x, cands[k].y
        reach = opt.max_speed_mps * np.maximum(t[k] - ts, 1e-3)[:, None]
        if walk is None:
            d = np.hypot(cx[None, :] - x[:, None], cy[None, :] - y[:, None])
            log_move = -0.5 * (np.maximum(d - reach, 0.0) / 3.0) ** 2
        else:
            log_move = _shaped_move(walk, t, k, ts, x, y, cx, cy, reach, opt.lateral_sigma_m)
        total = delta[:, None] + np.maximum(log_move, opt.jump_log_prob)
        back = np.argmax(total, axis=0)
        carried = np.argsort(-delta)[:opt.top_k]
        x, y = np.concatenate([cx, x[carried]]), np.concatenate([cy, y[carried]])
        ts = np.concatenate([np.full(len(s), t[k]), ts[carried]])
        ref = np.concatenate([np.arange(len(s)), np.full(len(carried), -1)])
        delta = np.concatenate([total[back, np.arange(len(s))] + s / opt.smooth_temperature,
                                delta[carried] + opt.coast_score / opt.smooth_temperature])
        steps.append((ref, np.concatenate([back, carried])))
    j, path = int(np.argmax(delta)), []
    for ref, back in reversed(steps):
        path.append(int(ref[j]))
        if back is not None:
            j = int(back[j])
    return path[::-1]


def filled_headings(heading_deg):
    """The frames' headings with the few unknown ones (NaN) filled from their neighbours;
    None when fewer than half are known (the route's shape is then not used)."""
    if heading_deg is None:
        return None
    h = np.asarray(heading_deg, float)
    known = np.isfinite(h)
    if known.sum() < max(2, len(h) / 2):
        return None
    i, r = np.arange(len(h)), np.radians(h[known])
    return np.degrees(np.arctan2(np.interp(i, i[known], np.sin(r)), np.interp(i, i[known], np.cos(r))))


def heading_walk(t, heading_deg):
    """(N, 2) positions of a unit-speed walk along the frames' headings (at times ``t``, s):
    each step along the mean of the headings at its two ends."""
    h = np.radians(heading_deg)
    dt = np.diff(t, prepend=t[0])
    mid = np.arctan2(np.sin(h) + np.sin(np.roll(h, 1)), np.cos(h) + np.cos(np.roll(h, 1)))
    mid[0] = h[0]
    return np.column_stack([np.cumsum(dt * np.sin(mid)), np.cumsum(dt * np.cos(mid))])


def _shaped_move(walk, t, k, ts, x, y, cx, cy, reach, lateral_sigma):
    """Log-probability (S, C) of moving from the states (at x, y, time ts) to frame k's
    candidates (cx, cy) along the heading walk (``viterbi``)."""
    wx, wy = np.interp(ts, t, walk[:, 0]), np.interp(ts, t, walk[:, 1])
    ex, ey = walk[k, 0] - wx, walk[k, 1] - wy
    length = np.hypot(ex, ey)
    straight = length > 1e-6
    ux = np.where(straight, ex / np.where(straight, length, 1.0), 0.0)[:, None]
    uy = np.where(straight, ey / np.where(straight, length, 1.0), 0.0)[:, None]
    dx, dy = cx[None, :] - x[:, None], cy[None, :] - y[:, None]
    along = dx * ux + dy * uy
    lateral = np.where(straight[:, None], dx * uy - dy * ux, np.hypot(dx, dy))
    off = np.maximum(-along - lateral_sigma, 0.0) + np.maximum(along - reach, 0.0)
    return -0.5 * (lateral / lateral_sigma) ** 2 - 0.5 * (off / 3.0) ** 2


def interpolate_skipped(*, order, path, time_ns, estimates, tile_x, tile_y, heading_deg=None):
    """Frames ``order`` whose smoothed ``path`` coasted (-1): position interpolated in
    time between the frames it kept (along the route's shape when every frame's
    ``heading_deg`` is known: ``dead_reckoned``), the nearest tile (of those at ``tile_x``,
    ``tile_y``), no score, flagged; written into ``estimates`` (``candidates.Estimates``)."""
    skipped, kept = order[path < 0], order[path >= 0]
    if not len(skipped) or not len(kept):
        return
    t = np.asarray(time_ns, float)
    t = t if np.all(t[order] > 0) else np.arange(len(t), dtype=float)
    heading = None if heading_deg is None else filled_headings(np.asarray(heading_deg, float)[order])
    if heading is not None and len(kept) > 1:
        estimates.x[skipped], estimates.y[skipped] = dead_reckoned(
            t=t[order] / 1e9, heading_deg=heading, kept=path >= 0,
            x=estimates.x[order], y=estimates.y[order])
    else:
        for est in (estimates.x, estimates.y):
            est[skipped] = np.interp(t[skipped], t[kept], est[kept])
    estimates.tile[skipped] = np.argmin(np.hypot(tile_x[None] - estimates.x[skipped, None],
                                                 tile_y[None] - estimates.y[skipped, None]), axis=1) + 1
    estimates.score[skipped] = np.nan
    for i in skipped:
        estimates.flag(i, "smoothing: interpolated between neighbouring frames")


def dead_reckoned(*, t, heading_deg, kept, x, y):
    """Positions of the frames not ``kept`` (time order, ``t`` in s) along the route's shape: the
    walk integrated from the frames' headings (unit speed), scaled per gap so it starts and ends on
    the kept frames around it, the rest of the end-point mismatch spread linearly in time (a
    straight interpolation cuts every corner the route turns while coasting). Frames before the
    first or after the last kept one follow the headings at the kept track's median speed."""
    walk = heading_walk(t, heading_deg)
    k = np.nonzero(kept)[0]
    pos = np.column_stack([x, y]).astype(float)
    steps = np.hypot(*np.diff(pos[k], axis=0).T) / np.maximum(np.hypot(*np.diff(walk[k], axis=0).T), 1e-6)
    speed = float(np.median(steps)) if len(steps) else 1.0
    for a, b in zip(k[:-1], k[1:]):
        if b - a < 2:
            continue
        inner = np.arange(a + 1, b)
        span = walk[b] - walk[a]
        scale = np.hypot(*(pos[b] - pos[a])) / max(np.hypot(*span), 1e-6)
        scale = min(scale, 2.0 * speed) if np.hypot(*span) > 1e-3 else speed
        rest = (pos[b] - pos[a]) - scale * span
        w = ((t[inner] - t[a]) / max(t[b] - t[a], 1e-9))[:, None]
        pos[inner] = pos[a] + scale * (walk[inner] - walk[a]) + w * rest
    for ends, anchor in ((np.arange(0, k[0]), k[0]), (np.arange(k[-1] + 1, len(t)), k[-1])):
        pos[ends] = pos[anchor] + speed * (walk[ends] - walk[anchor])
    out = ~np.asarray(kept, bool)
    return pos[out, 0], pos[out, 1]
