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

The street soundscape (``street_events``, ``simulate_street_audio``; issue
18) adds the urban classes of algorithms/audio/event_classes.py: each event
is synthesised once in its source's own time, placed at a distance and
bearing from the rider (some sources drive), and heard by the moving rider:
every track sample takes the source's signal at its emission time (distance
over the speed of sound, so the Doppler of both motions is exact) with
spherical spreading and a distance low-pass, over shared traffic noise.
"""
from __future__ import annotations

import wave
from dataclasses import dataclass, asdict
from pathlib import Path

import numpy as np

from ..atomic import atomic_open
from ..audio.event_classes import AUDIO_EVENT_CLASSES, AUDIO_EVENT_CODES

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


# ------------------------------------------------------------- street soundscape
SPEED_OF_SOUND = 343.0   # m/s at about 20 °C
SOURCE_RATE = 48000      # the sources' own sampling; tracks read it by interpolation
SOURCE_BAND_HZ = 16000.0  # sources are band-limited below it, so interpolation does not alias

# kind: (duration range s, distance range m, amplitude at 10 m, moving source speed range m/s)
STREET_SOURCES = {
    "car_horn": ((0.35, 1.6), (8.0, 50.0), 0.35, (0.0, 0.0)),
    "siren": ((2.5, 4.5), (15.0, 70.0), 0.5, (6.0, 14.0)),
    "dog_bark": ((0.3, 1.8), (4.0, 25.0), 0.3, (0.0, 0.0)),
    "engine_idling": ((2.0, 4.5), (4.0, 20.0), 0.15, (0.0, 0.0)),
    "jackhammer": ((1.5, 3.5), (10.0, 50.0), 0.35, (0.0, 0.0)),
    "drilling": ((1.0, 3.5), (5.0, 30.0), 0.16, (0.0, 0.0)),
    "children_playing": ((2.0, 4.0), (5.0, 25.0), 0.25, (0.0, 0.0)),
    "street_music": ((2.0, 4.5), (5.0, 25.0), 0.2, (0.0, 0.0)),
    "bicycle_bell": ((0.4, 1.6), (3.0, 20.0), 0.12, (0.0, 5.0)),
    "footsteps": ((1.5, 4.0), (1.5, 5.0), 0.07, (0.0, 0.0)),
    "door_slam": ((0.4, 0.9), (3.0, 25.0), 0.22, (0.0, 0.0)),
    "bus": ((2.5, 4.5), (6.0, 30.0), 0.2, (2.0, 6.0)),
}
assert set(STREET_SOURCES) == set(AUDIO_EVENT_CLASSES)


@dataclass
class Listener:
    """The rider's ears: positions (world metres) at recorder times; held
    still before the first and after the last time."""
    t_s: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def at(self, times):
        times = np.asarray(times, float)
        return np.interp(times, self.t_s, self.x), np.interp(times, self.t_s, self.y)


@dataclass
class StreetEvent:
    onset_s: float         # recorder time its first sound reaches the rider
    kind: str              # one of AUDIO_EVENT_CLASSES
    duration_s: float      # in the source's own time
    distance_m: float      # source to rider at the onset
    bearing_deg: float     # compass direction from the rider to the source at the onset
    amplitude: float       # peak at 10 m (full scale = 1) before track gain
    speed_mps: float = 0.0  # a driving source's speed ...
    course_deg: float = 0.0  # ... and compass course
    seed: int = 0          # fixes the synthesis


def street_events(duration_s: float, listener: Listener, seed: int = 0, margin_s: float = 1.0,
                  gap_s=(1.5, 5.0)) -> list[StreetEvent]:
    """A seeded street soundscape: events one after another with a quiet gap
    of ``gap_s`` between them, the classes in shuffled rounds so each appears
    about equally, distances and levels drawn per event."""
    rng = np.random.default_rng([seed, 18])
    events, t, round_ = [], margin_s + float(rng.uniform(0.0, gap_s[0])), []
    while True:
        if not round_:
            round_ = list(rng.permutation(AUDIO_EVENT_CLASSES))
        kind = str(round_.pop())
        (d_lo, d_hi), (r_lo, r_hi), level, (v_lo, v_hi) = STREET_SOURCES[kind]
        event_seed = int(rng.integers(0, 2**31 - 1))
        duration = _source_duration(kind, event_seed)
        # distances log-uniform: as many near as far events per octave
        distance = float(np.exp(rng.uniform(np.log(r_lo), np.log(r_hi))))
        speed = float(rng.uniform(v_lo, v_hi))
        # the tail may come later than the source's duration by the change in distance
        tail_s = duration * (1.0 + 20.0 / SPEED_OF_SOUND) + distance / SPEED_OF_SOUND
        if t + tail_s > duration_s - margin_s:
            break
        events.append(StreetEvent(onset_s=t, kind=kind, duration_s=duration, distance_m=distance,
                                  bearing_deg=float(rng.uniform(0.0, 360.0)),
                                  amplitude=float(level * 10.0 ** rng.uniform(-0.2, 0.2)),
                                  speed_mps=speed, course_deg=float(rng.uniform(0.0, 360.0)),
                                  seed=event_seed))
        t += tail_s + float(rng.uniform(*gap_s))
    return events


def _source_duration(kind, seed):
    return float(np.random.default_rng(seed).uniform(*STREET_SOURCES[kind][0]))


def _phase(freq_hz, rate):
    """Phase of an oscillator whose frequency changes sample by sample."""
    return 2 * np.pi * np.cumsum(np.broadcast_to(freq_hz, np.shape(freq_hz))) / rate


def _harmonics(phase, amplitudes, fundamental_hz, rate):
    """Sum of harmonics k·phase, each silenced where k·f0 nears the source band's edge."""
    out = np.zeros(np.shape(phase))
    for k, a in enumerate(amplitudes, start=1):
        audible = (k * np.asarray(fundamental_hz)) < SOURCE_BAND_HZ
        out += a * np.sin(k * phase) * audible
    return out


def _band_noise(rng, n, lo, hi, rate, order=2):
    from scipy.signal import butter, sosfilt
    x = rng.standard_normal(n)
    sos = butter(order, [lo / (rate / 2), min(hi, 0.45 * rate) / (rate / 2)], btype="band", output="sos")
    return sosfilt(sos, x)


def _decay(n, rate, tau_s, attack_s=0.002):
    t = np.arange(n) / rate
    return np.exp(-t / tau_s) * np.minimum(1.0, t / max(attack_s, 1e-4))


def _gate(n, rate, attack_s, release_s):
    """Flat envelope with raised-cosine ends."""
    t = np.arange(n) / rate
    up = np.minimum(1.0, t / attack_s)
    down = np.minimum(1.0, (n / rate - t) / release_s)
    return np.clip(np.minimum(up, down), 0.0, 1.0) ** 2


def _place(out, start_s, clip, rate):
    i = int(round(start_s * rate))
    if i >= out.size:
        return
    clip = clip[:out.size - i]
    out[i:i + clip.size] += clip


def _synth_car_horn(rng, n, fs):
    f0 = rng.uniform(330.0, 520.0)
    f1 = f0 * rng.uniform(1.18, 1.30)
    out = np.zeros(n)
    honks = 1 if n / fs < 0.6 else int(rng.integers(1, 4))
    edges = np.sort(rng.uniform(0.15, 0.85, honks - 1)) * n if honks > 1 else np.array([])
    bounds = np.concatenate([[0], edges, [n]]).astype(int)
    amps = 1.0 / np.arange(1, 13) ** rng.uniform(0.6, 1.0)
    for a, b in zip(bounds[:-1], bounds[1:]):
        m = int((b - a) * (0.75 if honks > 1 else 1.0))
        ph0, ph1 = _phase(np.full(m, f0), fs), _phase(np.full(m, f1), fs)
        tone = _harmonics(ph0, amps, f0, fs) + _harmonics(ph1, amps, f1, fs)
        out[a:a + m] = tone * _gate(m, fs, 0.008, 0.02)
    return out


def _synth_siren(rng, n, fs):
    t = np.arange(n) / fs
    lo, hi = rng.uniform(500.0, 800.0), rng.uniform(1200.0, 1700.0)
    mode = rng.integers(0, 3)
    if mode == 0:      # wail
        f = lo + (hi - lo) * (0.5 - 0.5 * np.cos(2 * np.pi * t / rng.uniform(2.0, 4.0)))
    elif mode == 1:    # yelp
        f = lo + (hi - lo) * np.mod(t / rng.uniform(0.22, 0.4), 1.0)
    else:              # hi-lo
        f = np.where(np.mod(t / rng.uniform(0.8, 1.1), 1.0) < 0.5, hi * 0.8, lo * 1.1)
    amps = 1.0 / np.arange(1, 7) ** 1.2
    return _harmonics(_phase(f, fs), amps, f, fs) * _gate(n, fs, 0.04, 0.05)


def _synth_dog_bark(rng, n, fs):
    out = np.zeros(n)
    barks = int(rng.integers(1, 5))
    starts = np.cumsum(np.concatenate([[0.0], rng.uniform(0.25, 0.6, barks - 1)]))
    for s in starts[starts < n / fs - 0.1]:
        m = int(rng.uniform(0.08, 0.2) * fs)
        f0 = rng.uniform(350.0, 800.0) * np.linspace(1.0, rng.uniform(0.6, 0.8), m)
        voiced = _harmonics(_phase(f0, fs), 1.0 / np.arange(1, 16), f0, fs)
        breath = _band_noise(rng, m, 500.0, 4000.0, fs) * 3.0
        env = _decay(m, fs, m / fs / 2.5, 0.005)
        out_clip = (voiced + rng.uniform(0.2, 0.6) * breath) * env
        _place(out, s, out_clip * rng.uniform(0.6, 1.0), fs)
    from scipy.signal import butter, sosfilt
    return sosfilt(butter(1, [400 / (fs / 2), 3500 / (fs / 2)], btype="band", output="sos"), out)


def _synth_engine(rng, n, fs, f_start, f_end, harmonics=40):
    f = np.linspace(f_start, f_end, n) * (1.0 + 0.02 * _smooth_noise(rng, n, fs, 8.0))
    amps = rng.uniform(0.3, 1.0, harmonics) / np.arange(1, harmonics + 1) ** 0.7
    firing = _harmonics(_phase(f, fs), amps, f, fs)
    rough = _band_noise(rng, n, 40.0, 1200.0, fs) * 2.0
    return firing + rng.uniform(0.2, 0.5) * rough


def _smooth_noise(rng, n, fs, hz):
    """Noise varying at about ``hz``, unit spread."""
    from scipy.signal import butter, sosfiltfilt
    x = sosfiltfilt(butter(2, hz / (fs / 2), output="sos"), rng.standard_normal(n))
    return x / (np.std(x) or 1.0)


def _synth_engine_idling(rng, n, fs):
    crank = int(rng.uniform(0.3, 0.6) * fs)
    t = np.arange(crank) / fs
    starter = _harmonics(_phase(np.full(crank, rng.uniform(150.0, 250.0)), fs),
                         1.0 / np.arange(1, 10), 200.0, fs)
    starter *= 0.6 + 0.4 * np.sin(2 * np.pi * rng.uniform(8.0, 12.0) * t)
    f_idle = rng.uniform(25.0, 45.0)
    idle = _synth_engine(rng, n, fs, f_idle * 1.6, f_idle)
    idle *= np.minimum(1.0, np.maximum(0.0, (np.arange(n) - crank * 0.7) / (0.1 * fs)))
    out = idle
    out[:crank] += starter * 2.0
    from scipy.signal import butter, sosfilt
    return sosfilt(butter(2, 3000 / (fs / 2), output="sos"), out) * _gate(n, fs, 0.02, 0.1)


def _synth_jackhammer(rng, n, fs):
    from scipy.signal import fftconvolve
    rate = rng.uniform(12.0, 25.0)
    times = np.cumsum(rng.normal(1.0 / rate, 0.06 / rate, int(n / fs * rate) + 2))
    pulses = np.zeros(n)
    for t in times[times < n / fs]:
        pulses[int(t * fs)] += rng.uniform(0.7, 1.0)
    k = int(0.06 * fs)
    tk = np.arange(k) / fs
    kernel = rng.standard_normal(k) * np.exp(-tk / rng.uniform(0.005, 0.015))
    for f in rng.uniform(1000.0, 4000.0, 3):
        kernel += 0.6 * np.sin(2 * np.pi * f * tk) * np.exp(-tk / 0.03)
    hum = 0.05 * _harmonics(_phase(np.full(n, rng.uniform(50.0, 100.0)), fs), [1, 0.5, 0.3], 100.0, fs)
    return fftconvolve(pulses, kernel)[:n] + hum * _gate(n, fs, 0.02, 0.05)


def _synth_drilling(rng, n, fs):
    spin_up = np.minimum(1.0, 0.6 + 0.4 * np.arange(n) / (0.15 * fs))
    f = rng.uniform(1000.0, 2500.0) * spin_up * (1.0 + 0.04 * _smooth_noise(rng, n, fs, rng.uniform(2.0, 5.0)))
    whine = _harmonics(_phase(f, fs), [1.0, 0.5, 0.3, 0.2], f, fs)
    grind = _band_noise(rng, n, 2000.0, 8000.0, fs) * 3.0
    grind *= 1.0 + 0.6 * np.sin(2 * np.pi * rng.uniform(30.0, 60.0) * np.arange(n) / fs)
    return (whine + rng.uniform(0.3, 0.8) * grind) * _gate(n, fs, 0.03, 0.05)


def _voice(rng, m, fs, f0_hz, formants):
    from scipy.signal import butter, sosfilt
    contour = f0_hz * (1.0 + rng.uniform(-0.3, 0.8) * np.sin(np.pi * np.arange(m) / m))
    source = _harmonics(_phase(contour, fs), 1.0 / np.arange(1, 13), contour, fs)
    out = np.zeros(m)
    for f in formants:
        out += sosfilt(butter(1, [0.8 * f / (fs / 2), 1.2 * f / (fs / 2)], btype="band", output="sos"), source)
    return out * _gate(m, fs, 0.015, 0.03)


def _synth_children_playing(rng, n, fs):
    out = np.zeros(n)
    for v in range(int(rng.integers(3, 7))):
        f0 = rng.uniform(250.0, 450.0)
        t = 0.0 if v == 0 else float(rng.uniform(0.1, 0.6))   # one child starts it, loudly
        while t < n / fs - 0.1:
            m = int(rng.uniform(0.08, 0.35) * fs)
            formants = (rng.uniform(600.0, 1000.0), rng.uniform(1200.0, 2500.0), rng.uniform(2800.0, 3800.0))
            shriek = rng.uniform(1.0, 2.0) if rng.random() < 0.2 else 1.0
            loudness = 1.0 if t == 0.0 else rng.uniform(0.4, 1.0)
            _place(out, t, _voice(rng, m, fs, f0 * shriek, formants) * loudness, fs)
            t += m / fs + rng.uniform(0.03, 0.3)
    return out


def _synth_street_music(rng, n, fs):
    out = np.zeros(n)
    root = rng.uniform(150.0, 400.0)
    scale = np.array([0, 2, 4, 7, 9, 12, 14, 16]) if rng.random() < 0.5 else np.array([0, 3, 5, 7, 10, 12, 15, 17])
    plucked = rng.random() < 0.5
    step = 1.0 / rng.uniform(3.0, 6.0)
    amps = 1.0 / np.arange(1, 11) ** (1.5 if plucked else 0.8)
    t = 0.0
    while t < n / fs - 0.05:
        m = int((rng.uniform(0.4, 0.9) if plucked else step * rng.choice([1, 1, 2])) * fs)
        for note in rng.choice(scale, int(rng.integers(1, 3)), replace=False):
            f = root * 2 ** (note / 12.0) * (1.0 + 0.004 * np.sin(2 * np.pi * 5.5 * np.arange(m) / fs))
            env = _decay(m, fs, rng.uniform(0.2, 0.5), 0.004) if plucked else _gate(m, fs, 0.02, 0.04)
            _place(out, t, _harmonics(_phase(f, fs), amps, f, fs) * env, fs)
        t += step * rng.choice([1, 1, 2])
    return out


def _synth_bicycle_bell(rng, n, fs):
    out = np.zeros(n)
    f0 = rng.uniform(2500.0, 4500.0)
    ratios = np.array([1.0, 1.005, 1.51, 2.13, 2.75])
    amps = np.array([1.0, 0.7, 0.5, 0.3, 0.2])
    trill = rng.random() < 0.5
    gap = 1.0 / rng.uniform(14.0, 20.0) if trill else rng.uniform(0.12, 0.25)
    strikes = int(rng.integers(2, 8)) if trill else int(rng.integers(1, 4))
    tau = rng.uniform(0.2, 0.5)
    for k in range(strikes):
        m = n - int(k * gap * fs)
        if m <= 0:
            break
        t = np.arange(m) / fs
        ring = sum(a * np.sin(2 * np.pi * f0 * r * t + rng.uniform(0, 2 * np.pi)) for r, a in zip(ratios, amps))
        _place(out, k * gap, ring * _decay(m, fs, tau, 0.001) * rng.uniform(0.6, 1.0), fs)
    return out


def _synth_footsteps(rng, n, fs):
    from scipy.signal import butter, sosfilt
    out = np.zeros(n)
    period = 1.0 / rng.uniform(1.6, 2.3)
    gravel = rng.random() < 0.4
    t = 0.0
    while t < n / fs - 0.05:
        m = int(0.1 * fs)
        heel = sosfilt(butter(2, 300 / (fs / 2), output="sos"), rng.standard_normal(m)) * 6.0
        scuff = _band_noise(rng, m, 1000.0, 6000.0 if gravel else 4000.0, fs) * (4.0 if gravel else 2.0)
        step = heel * _decay(m, fs, 0.015, 0.002) + scuff * _decay(m, fs, rng.uniform(0.02, 0.05), 0.004)
        _place(out, t, step * rng.uniform(0.6, 1.0), fs)
        t += period * rng.uniform(0.93, 1.07)
    return out


def _synth_door_slam(rng, n, fs):
    t = np.arange(n) / fs
    thump = sum(np.sin(2 * np.pi * f * t) for f in rng.uniform(50.0, 150.0, 3)) * _decay(n, fs, rng.uniform(0.06, 0.12), 0.002)
    click = np.zeros(n)
    _place(click, rng.uniform(0.01, 0.03), _band_noise(rng, int(0.01 * fs), 2000.0, 6000.0, fs) * 4.0, fs)
    rattle = _band_noise(rng, n, 300.0, 2000.0, fs) * 2.0 * _decay(n, fs, 0.15, 0.003)
    tail = _band_noise(rng, n, 100.0, 1500.0, fs) * 0.6 * _decay(n, fs, rng.uniform(0.2, 0.4), 0.01)
    return thump + click + rattle + tail


def _synth_bus(rng, n, fs):
    hiss_n = int(rng.uniform(0.3, 0.6) * fs)
    hiss = np.zeros(n)
    hiss[:hiss_n] = _band_noise(rng, hiss_n, 2000.0, 10000.0, fs) * 4.0 * _decay(hiss_n, fs, hiss_n / fs / 2, 0.004)
    start = int(rng.uniform(0.1, 0.3) * fs)
    engine = np.zeros(n)
    engine[start:] = _synth_engine(rng, n - start, fs, rng.uniform(18.0, 24.0), rng.uniform(38.0, 50.0), 30)
    engine[start:] *= _gate(n - start, fs, 0.15, 0.1)
    return hiss + 0.8 * engine


SYNTHESIZERS = {"car_horn": _synth_car_horn, "siren": _synth_siren, "dog_bark": _synth_dog_bark,
                "engine_idling": _synth_engine_idling, "jackhammer": _synth_jackhammer,
                "drilling": _synth_drilling, "children_playing": _synth_children_playing,
                "street_music": _synth_street_music, "bicycle_bell": _synth_bicycle_bell,
                "footsteps": _synth_footsteps, "door_slam": _synth_door_slam, "bus": _synth_bus}


def synthesize_source(kind: str, seed: int, distance_m: float = 10.0) -> np.ndarray:
    """The source's signal in its own time at SOURCE_RATE, peak 1, band-limited
    and low-passed the more the farther it is (air absorption, roughly)."""
    from scipy.signal import butter, sosfilt
    if kind not in SYNTHESIZERS:
        raise ValueError(f"unknown street sound {kind!r}; one of {AUDIO_EVENT_CLASSES}")
    rng = np.random.default_rng(seed)
    n = int(round(rng.uniform(*STREET_SOURCES[kind][0]) * SOURCE_RATE))   # = _source_duration
    x = SYNTHESIZERS[kind](rng, n, SOURCE_RATE)
    cutoff = float(np.clip(SOURCE_BAND_HZ * (8.0 / max(distance_m, 1.0)) ** 0.4, 4000.0, SOURCE_BAND_HZ))
    x = sosfilt(butter(4, cutoff / (SOURCE_RATE / 2), output="sos"), x)
    x *= _gate(n, SOURCE_RATE, 0.001, 0.02)     # no click where the clip ends
    return x / (np.max(np.abs(x)) or 1.0)


def _compass(deg):
    r = np.radians(deg)
    return np.sin(r), np.cos(r)


def _event_geometry(ev: StreetEvent, listener: Listener):
    """Source position at its emission start, velocity, and the emission start time."""
    lx, ly = listener.at(ev.onset_s)
    bx, by = _compass(ev.bearing_deg)
    vx, vy = _compass(ev.course_deg)
    source = np.array([float(lx) + ev.distance_m * bx, float(ly) + ev.distance_m * by])
    velocity = ev.speed_mps * np.array([vx, vy])
    return source, velocity, ev.onset_s - ev.distance_m / SPEED_OF_SOUND


def heard(times_s, clip, ev: StreetEvent, listener: Listener):
    """What the rider hears of *ev* (source signal *clip*) at recorder times
    *times_s*, before track gain, and where the sound is inside the clip.
    Each sample reads the source at the time the sound left it (the retarded
    time, solved by fixed-point iteration: both speeds are far below the
    speed of sound), scaled by spherical spreading."""
    source, velocity, emitted_s = _event_geometry(ev, listener)
    t = np.asarray(times_s, float)
    lx, ly = listener.at(t)
    tau = t - ev.distance_m / SPEED_OF_SOUND
    for _ in range(4):
        sx = source[0] + velocity[0] * (tau - emitted_s)
        sy = source[1] + velocity[1] * (tau - emitted_s)
        distance = np.maximum(np.hypot(lx - sx, ly - sy), 1.0)
        tau = t - distance / SPEED_OF_SOUND
    u = (tau - emitted_s) * SOURCE_RATE
    inside = (u >= 0) & (u <= clip.size - 1)
    return ev.amplitude * np.interp(u, np.arange(clip.size), clip) * inside * (10.0 / distance), inside


def _hear_event(out, rate, track_start_s, ev, clip, listener, gain):
    """Add what the rider hears of *ev* into a track whose sample 0 is at
    recorder time *track_start_s*; returns the recorder time of its last sound."""
    span_s = clip.size / SOURCE_RATE
    t_first = ev.onset_s - 0.01
    t_last = ev.onset_s + span_s * (1.0 + 30.0 / SPEED_OF_SOUND) + 100.0 / SPEED_OF_SOUND
    i0 = max(0, int(np.floor((t_first - track_start_s) * rate)))
    i1 = min(out.size, int(np.ceil((t_last - track_start_s) * rate)) + 1)
    if i1 <= i0:
        return None
    t = track_start_s + np.arange(i0, i1) / rate
    signal, inside = heard(t, clip, ev, listener)
    out[i0:i1] += gain * signal
    return float(t[inside][-1]) if inside.any() else None


def _traffic(n, rate, rng, level):
    """Traffic a street away: a rumble that swells slowly, tyre noise of cars
    passing (smooth rises, no onsets), a distant hum."""
    from scipy.signal import butter, sosfilt
    rumble = sosfilt(butter(2, 400.0 / (rate / 2), output="sos"), rng.standard_normal(n))
    rumble += 0.3 * sosfilt(butter(1, 2000.0 / (rate / 2), output="sos"), rng.standard_normal(n))
    rumble *= 10.0 ** (0.2 * _smooth_noise(rng, n, rate, 0.1))
    rumble *= level / (np.std(rumble) or 1.0)
    t = np.arange(n) / rate
    for centre in np.cumsum(rng.exponential(6.0, int(n / rate / 6.0) + 3)):
        if centre > n / rate + 3:
            break
        width = rng.uniform(0.8, 2.5)
        lo, hi = max(0, int((centre - 4 * width) * rate)), min(n, int((centre + 4 * width) * rate))
        if hi <= lo:
            continue
        tyres = _band_noise(rng, hi - lo, 200.0, 2500.0, rate)
        tyres *= rng.uniform(0.5, 1.5) * level / (np.std(tyres) or 1.0)
        rumble[lo:hi] += tyres / (1.0 + ((t[lo:hi] - centre) / width) ** 2)
    return rumble


def simulate_street_audio(duration_s: float, listener: Listener, events=None, recorder_rate: int = 48000,
                          camera_rate: int | None = 44100, lag_s: float = 1.2345, seed: int = 0,
                          camera_duration_s: float | None = None, recorder_gain: float = 0.7,
                          camera_gain: float = 0.45, recorder_noise: float = 0.002,
                          camera_noise: float = 0.006, camera_lowpass_hz: float = 12000.0,
                          traffic_level: float = 0.008):
    """Render the recorder and camera tracks (mono int16) of the street
    soundscape heard by the moving *listener* (recorder time).

    *events*: StreetEvents (default ``street_events``). Timeline as in
    ``simulate_audio``. With ``camera_rate=None`` only the recorder track is
    rendered (training). Returns ``(recorder, camera or None, truth)``;
    truth lists each event: class, code, onset and end (recorder time and
    camera time), source position and distance, the rider's position at the
    onset, and the synthesis parameters.
    """
    if events is None:
        events = street_events(duration_s, listener, seed)
    events = [e if isinstance(e, StreetEvent) else StreetEvent(**e) for e in events]
    rng = np.random.default_rng([seed, 7919])
    cam_dur = duration_s if camera_duration_s is None else camera_duration_s
    # shared traffic over both tracks' span, in recorder time
    span_lo = min(0.0, lag_s) if camera_rate else 0.0
    span_hi = max(duration_s, lag_s + cam_dur) if camera_rate else duration_s
    n_span = int(np.ceil((span_hi - span_lo) * recorder_rate)) + 2
    traffic = _traffic(n_span, recorder_rate, rng, traffic_level)
    span_t = span_lo + np.arange(n_span) / recorder_rate
    n_rec = int(round(duration_s * recorder_rate))
    rec = recorder_gain * np.interp(np.arange(n_rec) / recorder_rate, span_t, traffic)
    rec += rng.normal(0.0, recorder_noise, n_rec)
    cam = None
    if camera_rate:
        n_cam = int(round(cam_dur * camera_rate))
        cam = camera_gain * np.interp(lag_s + np.arange(n_cam) / camera_rate, span_t, traffic)
        cam += rng.normal(0.0, camera_noise, n_cam)
    rows = []
    for ev in events:
        clip = synthesize_source(ev.kind, ev.seed, ev.distance_m)
        end_s = _hear_event(rec, recorder_rate, 0.0, ev, clip, listener, recorder_gain)
        if cam is not None:
            _hear_event(cam, camera_rate, lag_s, ev, clip, listener, camera_gain)
        source, _velocity, _emitted = _event_geometry(ev, listener)
        lx, ly = listener.at(ev.onset_s)
        rows.append(dict(asdict(ev), code=AUDIO_EVENT_CODES[ev.kind],
                         end_s=float(end_s if end_s is not None else ev.onset_s + ev.duration_s),
                         camera_onset_s=float(ev.onset_s - lag_s),
                         source_x=float(source[0]), source_y=float(source[1]),
                         listener_x=float(lx), listener_y=float(ly)))
    if cam is not None and camera_lowpass_hz and camera_lowpass_hz < camera_rate / 2:
        from scipy.signal import butter, sosfiltfilt
        cam = sosfiltfilt(butter(4, camera_lowpass_hz / (camera_rate / 2), output="sos"), cam)
    to16 = lambda x: np.clip(np.rint(x * 32767.0), -32768, 32767).astype(np.int16)  # noqa: E731
    truth = {
        "recorder_rate": int(recorder_rate), "camera_rate": int(camera_rate or 0),
        "lag_s": float(lag_s), "lag_samples_recorder_rate": float(lag_s * recorder_rate),
        "recorder_gain": recorder_gain, "camera_gain": camera_gain,
        "recorder_samples": n_rec, "camera_samples": 0 if cam is None else int(cam.size),
        "classes": list(AUDIO_EVENT_CLASSES), "speed_of_sound_mps": SPEED_OF_SOUND,
        "events": rows,
        "convention": "recorder time: seconds from the recorder's sample 0; onset_s is when the "
                      "event's first sound reaches the rider; camera sample 0 is at recorder time "
                      "lag_s; event at recorder time t is at camera time t - lag_s",
    }
    return to16(rec), (None if cam is None else to16(cam)), truth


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
