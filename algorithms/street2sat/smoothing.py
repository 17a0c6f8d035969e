"""Sequence smoothing of the improved method along the route: Viterbi over
the best candidates of each frame with a motion model (a speed limit between
frames), where a frame whose candidates all miss can be skipped and its
position interpolated in time between the frames the path kept."""
from __future__ import annotations

import numpy as np


def viterbi(cands, time_ns, opt):
    """Best candidate index per frame (``cands``: a ``candidates.Candidates`` per
    frame), -1 where the path coasts. ``opt``: the ``localize.Options``. Emissions score /
    smooth_temperature; transitions free up to max_speed * dt, Gaussian beyond (sigma
    3 m), floored at jump_log_prob. A frame whose candidates all miss the true place
    (the shortlist of ``ground_search`` can miss it) would force a jump or a wrong
    track, so every frame also offers "coast" states: the previous frame's best
    states carried over with their position and time and the emission coast_score,
    so the path skips the frame and the speed limit counts from the carried time."""
    if not cands:
        return []
    t = np.asarray(time_ns, float) / 1e9
    if not np.all(t > 0):
        t = np.arange(len(cands), dtype=float)
    s, x, y = cands[0].score, cands[0].x, cands[0].y
    # the states of the current frame: position, time of their frame, candidate (-1: coasting), score
    ts, ref, delta = np.full(len(s), t[0]), np.arange(len(s)), s / opt.smooth_temperature
    steps = [(ref, None)]
    for k in range(1, len(cands)):
        s, cx, cy = cands[k].score, cands[k].x, cands[k].y
        d = np.hypot(cx[None, :] - x[:, None], cy[None, :] - y[:, None])
        excess = np.maximum(d - opt.max_speed_mps * np.maximum(t[k] - ts, 1e-3)[:, None], 0.0)
        total = delta[:, None] + np.maximum(-0.5 * (excess / 3.0) ** 2, opt.jump_log_prob)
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


def interpolate_skipped(*, order, path, time_ns, estimates, tile_x, tile_y):
    """Frames ``order`` whose smoothed ``path`` coasted (-1): position interpolated in
    time between the frames it kept, the nearest tile (of those at ``tile_x``,
    ``tile_y``), no score, flagged; written into ``estimates`` (``candidates.Estimates``)."""
    skipped, kept = order[path < 0], order[path >= 0]
    if not len(skipped) or not len(kept):
        return
    t = np.asarray(time_ns, float)
    t = t if np.all(t[order] > 0) else np.arange(len(t), dtype=float)
    for est in (estimates.x, estimates.y):
        est[skipped] = np.interp(t[skipped], t[kept], est[kept])
    estimates.tile[skipped] = np.argmin(np.hypot(tile_x[None] - estimates.x[skipped, None],
                                                 tile_y[None] - estimates.y[skipped, None]), axis=1) + 1
    estimates.score[skipped] = np.nan
    for i in skipped:
        estimates.flag(i, "smoothing: interpolated between neighbouring frames")
