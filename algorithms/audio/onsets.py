"""Sound events in a log-mel spectrogram: onsets where the energy rises
sharply (spectral flux), each kept when what follows stands above what
came just before it; onsets less than ``group_gap_s`` apart make one event
(footsteps, barks, notes), which ends where the energy after its last onset
first falls back to the level before its first.

Judging each onset against the level just before it, not against a global
floor, lets traffic swell and ebb (its rises are slow, so they give no
onset) without being taken for events."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..progress import SILENT


@dataclass(frozen=True)
class OnsetSettings:
    contrast_db: float = 8.0         # loudest bands after the onset this far above before it: an event
    end_db: float = 3.0              # the event runs while its loudest bands stay this far above
    loud_bands: int = 12             # how many of the loudest bands are averaged
    before_s: tuple = (0.5, 0.05)    # the level before an onset: this window before it
    after_s: float = 0.08            # the peak after an onset: within this window (short: an earlier
                                     # noise flux peak must not borrow the event's rise)
    group_gap_s: float = 1.0         # an onset this soon after the last one continues its event
    max_duration_s: float = 12.0
    flux_mad: float = 2.0            # candidate onsets: flux peaks this many MADs above its median


@dataclass
class Segment:
    onset_frame: int
    end_frame: int               # last frame above the level before the onset
    contrast_db: float


def smoothed(mel_db: np.ndarray, hop_s: float, seconds: float = 0.05) -> np.ndarray:
    """Energy averaged over ``seconds`` (a noise band's frame-to-frame spread
    would otherwise read as a change)."""
    from scipy.ndimage import uniform_filter1d
    return uniform_filter1d(mel_db, max(1, int(round(seconds / hop_s))), axis=1, mode="nearest")


def spectral_flux(mel_db: np.ndarray, lag: int = 3) -> np.ndarray:
    """Per frame, the summed rise of every band over its maximum of the ``lag``
    frames before (a rise within a few frames: an onset, not a swell)."""
    from scipy.ndimage import maximum_filter1d
    before = maximum_filter1d(mel_db, lag, axis=1, origin=(lag - 1) // 2, mode="nearest")
    rise = np.zeros_like(mel_db)
    rise[:, 1:] = np.maximum(mel_db[:, 1:] - before[:, :-1], 0.0)
    return rise.sum(axis=0)


def candidate_onsets(flux: np.ndarray, hop_s: float, mads: float) -> np.ndarray:
    """Frames where the flux peaks (largest within ±50 ms) well above its median."""
    from scipy.ndimage import maximum_filter1d
    median = np.median(flux)
    spread = np.median(np.abs(flux - median)) or 1e-6
    peak = flux == maximum_filter1d(flux, 2 * max(1, int(round(0.05 / hop_s))) + 1, mode="nearest")
    return np.flatnonzero(peak & (flux > median + mads * spread))


def _loudest(values: np.ndarray, k: int) -> np.ndarray:
    k = min(k, values.shape[0])
    return np.partition(values, values.shape[0] - k, axis=0)[-k:].mean(axis=0)


def _contrast(level, onset, b0, b1, after, loud_bands):
    """The level before an onset (per band) and how far its loudest bands rise after it."""
    before = level[:, onset - b0:onset - b1 + 1].mean(axis=1, keepdims=True)
    # the peak after it: a footstep or a click is short, a mean over the window would hide it
    rise = _loudest(level[:, onset:onset + after].max(axis=1, keepdims=True) - before, loud_bands)
    return before, float(rise[0])


def detect_segments(mel_db: np.ndarray, hop_s: float, settings: OnsetSettings = OnsetSettings(),
                    progress=SILENT) -> list[Segment]:
    """The events of a spectrogram (frames of ``hop_s`` seconds), in time order."""
    level = smoothed(mel_db, hop_s)
    frames = level.shape[1]
    b0, b1 = (max(1, int(round(s / hop_s))) for s in settings.before_s)
    after = max(1, int(round(settings.after_s / hop_s)))
    group_gap = int(round(settings.group_gap_s / hop_s))
    longest = int(round(settings.max_duration_s / hop_s))
    # onsets that rise above what came before them, grouped into events
    groups = []     # [first onset, last onset, level before the first, contrast]
    for count, onset in enumerate(candidate_onsets(spectral_flux(mel_db), hop_s, settings.flux_mad)):
        if onset < b0 or onset + after > frames:
            continue
        before, contrast = _contrast(level, onset, b0, b1, after, settings.loud_bands)
        if contrast < settings.contrast_db:
            continue
        if groups and onset - groups[-1][1] <= group_gap:
            groups[-1][1] = onset
        else:
            groups.append([onset, onset, before, contrast])
        if count % 200 == 0:
            progress.check()
    segments = []
    for k, (first, last, before, contrast) in enumerate(groups):
        # the event ends where its loudest bands first fall back near the level before it
        stop = min(frames, first + longest, groups[k + 1][0] if k + 1 < len(groups) else frames)
        tail = _loudest(level[:, last + after:stop] - before, settings.loud_bands)
        quiet = np.flatnonzero(tail < settings.end_db)
        end = last + after + (int(quiet[0]) - 1 if quiet.size else tail.size - 1)
        segments.append(Segment(onset_frame=int(first), end_frame=int(max(end, first)), contrast_db=contrast))
    return segments
