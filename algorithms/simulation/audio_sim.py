"""Two audio tracks of the same street sounds: the recorder's and the
action camera's, with a known lag between them (the testbed of audio
cross-correlation sync, METHOD.md §2).

Each sound event is a sum of analytic partials under a smooth envelope, so it
is evaluated exactly at each track's own sample instants: the two tracks
share the sound, not a resampled copy, and the true lag is known to the
nanosecond. Background noise, gains and a mild low-pass (the camera's small
microphone) differ per track.

Timeline: the recorder's sample 0 is recorder time 0. The camera's sample 0
is recorder time ``lag_s`` (the camera started ``lag_s`` later; negative:
earlier). An event at recorder time ``t`` is at camera time ``t - lag_s``.
"""
from __future__ import annotations

import wave
from dataclasses import dataclass, asdict
from pathlib import Path

import numpy as np

from ..atomic import atomic_open

EVENT_KINDS = ("clap", "horn", "bell", "door_slam")


@dataclass
class SoundEvent:
    time_s: float          # onset, recorder time (s)
    kind: str              # one of EVENT_KINDS
    amplitude: float = 0.5  # peak level before track gain (full scale = 1)
    seed: int = 0          # fixes the partials' random phases/frequencies


def random_events(duration_s: float, seed: int = 0, rate_per_min: float = 8.0,
                  margin_s: float = 0.5) -> list[SoundEvent]:
    """A seeded street soundscape: events of every kind at random times in
    ``[margin_s, duration_s - margin_s - 1.5]``, at least 0.8 s apart."""
    rng = np.random.default_rng(seed)
    n = max(len(EVENT_KINDS), int(round(duration_s / 60.0 * rate_per_min)))
    lo, hi = margin_s, max(margin_s + 0.1, duration_s - margin_s - 1.5)
    times = []
    for _ in range(50 * n):
        if len(times) == n:
            break
        t = float(rng.uniform(lo, hi))
        if all(abs(t - u) >= 0.8 for u in times):
            times.append(t)
    times.sort()
    kinds = [EVENT_KINDS[i % len(EVENT_KINDS)] for i in range(len(times))]
    rng.shuffle(kinds)
    return [SoundEvent(time_s=t, kind=k, amplitude=float(rng.uniform(0.3, 0.8)),
                       seed=int(rng.integers(0, 2**31 - 1))) for t, k in zip(times, kinds)]


def _partials(ev: SoundEvent):
    """(freqs Hz, amps, phases, decay s, duration s, attack s) of an event."""
    rng = np.random.default_rng(ev.seed)
    if ev.kind == "clap":       # broadband, 1-10 kHz, ~15 ms decay
        f = rng.uniform(800.0, 10000.0, 80)
        a = rng.uniform(0.5, 1.0, 80)
        decay, dur, attack = 0.015, 0.12, 0.0008
    elif ev.kind == "horn":     # two-tone car horn (harmonic), sustained
        f0 = rng.uniform(400.0, 440.0)
        f1 = f0 * rng.uniform(1.22, 1.28)
        f = np.concatenate([f0 * np.arange(1, 9), f1 * np.arange(1, 9)])
        a = np.concatenate([1.0 / np.arange(1, 9)] * 2)
        decay, dur, attack = 2.0, rng.uniform(0.35, 0.6), 0.01
    elif ev.kind == "bell":     # inharmonic partials, long ring
        f0 = rng.uniform(700.0, 1100.0)
        ratios = np.array([0.5, 1.0, 1.19, 1.56, 2.0, 2.51, 2.66, 3.01, 4.1])
        f = f0 * ratios
        a = np.array([0.6, 1.0, 0.8, 0.6, 0.5, 0.4, 0.35, 0.3, 0.2])
        decay, dur, attack = 0.35, 1.4, 0.002
    elif ev.kind == "door_slam":  # low thump + rattle
        f = np.concatenate([rng.uniform(40.0, 160.0, 12), rng.uniform(300.0, 2500.0, 25)])
        a = np.concatenate([np.full(12, 1.0), np.full(25, 0.25)])
        decay, dur, attack = 0.06, 0.4, 0.002
    else:
        raise ValueError(f"unknown sound event kind {ev.kind!r}; one of {EVENT_KINDS}")
    ph = rng.uniform(0.0, 2 * np.pi, f.size)
    return f, a, ph, decay, dur, attack


def _render_event(out: np.ndarray, rate: float, t0_track: float, ev: SoundEvent,
                  gain: float, nyquist_guard: float = 0.45) -> None:
    """Add *ev* (onset at track time *t0_track*) into *out* sampled at *rate*."""
    f, a, ph, decay, dur, attack = _partials(ev)
    keep = f < nyquist_guard * rate
    f, a, ph = f[keep], a[keep], ph[keep]
    i0 = max(0, int(np.floor(t0_track * rate)))
    i1 = min(out.size, int(np.ceil((t0_track + dur) * rate)) + 1)
    if i1 <= i0 or f.size == 0:
        return
    tau = np.arange(i0, i1) / rate - t0_track
    env = np.where(tau < 0, 0.0, np.exp(-np.clip(tau, 0, None) / decay))
    env *= np.where(tau < attack, 0.5 - 0.5 * np.cos(np.pi * np.clip(tau, 0, attack) / attack), 1.0)
    env *= np.where(tau > dur - 0.02, 0.5 + 0.5 * np.cos(np.pi * np.clip((tau - dur + 0.02) / 0.02, 0, 1)), 1.0)
    sig = np.zeros(tau.size)
    for fk, ak, pk in zip(f, a, ph):
        sig += ak * np.sin(2 * np.pi * fk * tau + pk)
    peak = np.max(np.abs(sig * env)) or 1.0
    out[i0:i1] += gain * ev.amplitude * sig * env / peak


def _background(n: int, rate: float, rng, level: float, lowpass_hz: float | None):
    """Street hum: white noise plus low-frequency rumble (traffic/wind)."""
    x = rng.normal(0.0, level, n)
    # rumble: 1-pole low-pass of white noise at ~150 Hz, then scaled
    a = np.exp(-2 * np.pi * 150.0 / rate)
    w = rng.normal(0.0, 1.0, n)
    from scipy.signal import lfilter
    rumble = lfilter([1 - a], [1, -a], w)
    rumble *= 2.0 * level / (np.std(rumble) or 1.0)
    x += rumble
    if lowpass_hz:
        from scipy.signal import butter, sosfiltfilt
        sos = butter(2, lowpass_hz / (rate / 2), output="sos")
        x = sosfiltfilt(sos, x)
    return x


def simulate_audio(duration_s: float, events=None, recorder_rate: int = 48000,
                   camera_rate: int = 44100, lag_s: float = 1.2345, seed: int = 0,
                   camera_duration_s: float | None = None,
                   recorder_gain: float = 0.7, camera_gain: float = 0.45,
                   recorder_noise: float = 0.004, camera_noise: float = 0.01,
                   camera_lowpass_hz: float = 12000.0):
    """Render the recorder and camera tracks (mono int16).

    *events*: SoundEvents in recorder time (default ``random_events``). The
    recorder track covers recorder time ``[0, duration_s)``; the camera track
    covers ``[lag_s, lag_s + camera_duration_s)`` (default *duration_s*).
    The camera's low-pass is zero-phase, so it does not shift the lag.

    Returns ``(recorder, camera, truth)``; truth holds the rates, ``lag_s``,
    ``lag_samples_recorder_rate`` (lag_s * recorder_rate), the gains and the
    events with their time in both tracks.
    """
    if events is None:
        events = random_events(duration_s, seed)
    events = [e if isinstance(e, SoundEvent) else SoundEvent(**e) for e in events]
    cam_dur = duration_s if camera_duration_s is None else camera_duration_s
    rng = np.random.default_rng(seed + 7919)
    n_rec = int(round(duration_s * recorder_rate))
    n_cam = int(round(cam_dur * camera_rate))
    rec = _background(n_rec, recorder_rate, rng, recorder_noise, None)
    cam = _background(n_cam, camera_rate, rng, camera_noise, None)
    cam_events = []
    for ev in events:
        _render_event(rec, recorder_rate, ev.time_s, ev, recorder_gain)
        t_cam = ev.time_s - lag_s
        _render_event(cam, camera_rate, t_cam, ev, camera_gain)
        cam_events.append(t_cam)
    if camera_lowpass_hz and camera_lowpass_hz < camera_rate / 2:
        from scipy.signal import butter, sosfiltfilt
        sos = butter(4, camera_lowpass_hz / (camera_rate / 2), output="sos")
        cam = sosfiltfilt(sos, cam)
    to16 = lambda x: np.clip(np.rint(x * 32767.0), -32768, 32767).astype(np.int16)  # noqa: E731
    truth = {
        "recorder_rate": int(recorder_rate), "camera_rate": int(camera_rate),
        "lag_s": float(lag_s), "lag_samples_recorder_rate": float(lag_s * recorder_rate),
        "recorder_gain": recorder_gain, "camera_gain": camera_gain,
        "recorder_samples": n_rec, "camera_samples": n_cam,
        "events": [dict(asdict(ev), camera_time_s=float(tc)) for ev, tc in zip(events, cam_events)],
        "convention": "camera sample 0 is at recorder time lag_s; "
                      "event at recorder time t is at camera time t - lag_s",
    }
    return to16(rec), to16(cam), truth


def write_wav(path, samples, rate: int) -> Path:
    """Write 16-bit PCM WAV with the standard ``wave`` module, atomically.
    *samples*: int16 (N,) mono or (N, channels)."""
    x = np.asarray(samples)
    if x.dtype != np.int16:
        raise ValueError(f"write_wav writes int16 samples, got {x.dtype}")
    ch = 1 if x.ndim == 1 else x.shape[1]
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        with wave.open(fh, "wb") as w:
            w.setnchannels(ch)
            w.setsampwidth(2)
            w.setframerate(int(rate))
            w.writeframes(np.ascontiguousarray(x, dtype="<i2").tobytes())
    return path


def read_wav(path):
    """Read a PCM WAV (8/16/24/32-bit) with ``wave``: returns
    ``(samples, rate)``, samples int16 (16-bit) or int32 (24-bit, 32-bit:
    value in the low 24/32 bits, sign-extended) or uint8 (8-bit), shape (N,)
    for mono else (N, channels)."""
    with wave.open(str(path), "rb") as w:
        ch, sw, rate, n = w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
        raw = w.readframes(n)
    if sw == 1:
        x = np.frombuffer(raw, np.uint8)
    elif sw == 2:
        x = np.frombuffer(raw, "<i2")
    elif sw == 3:
        b = np.frombuffer(raw, np.uint8).reshape(-1, 3).astype(np.int32)
        x = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        x = np.where(x >= 1 << 23, x - (1 << 24), x).astype(np.int32)
    elif sw == 4:
        x = np.frombuffer(raw, "<i4")
    else:
        raise ValueError(f"{path}: unsupported sample width {sw}")
    x = np.array(x)
    return (x if ch == 1 else x.reshape(-1, ch)), rate
