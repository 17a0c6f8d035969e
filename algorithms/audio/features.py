"""Log-mel spectrograms with numpy/scipy: the features the onset detector and
the classifier read. The mel filterbank is written here (the HTK mel scale,
triangles normalised to unit area) because the project carries no audio
library; scipy resamples."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from math import gcd

import numpy as np

from ..progress import SILENT, UserError

BLOCK_FRAMES = 6000   # spectra computed a minute at a time (at 10 ms hops), never the whole track


@dataclass(frozen=True)
class LogMelSpec:
    """How the features are computed; a model's contract carries it (input key ``log_mel``)."""
    sample_rate: int = 16000
    n_fft: int = 512
    hop: int = 160
    n_mels: int = 64
    fmin_hz: float = 50.0
    fmax_hz: float = 7600.0

    @property
    def hop_s(self) -> float:
        return self.hop / self.sample_rate

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source="model"):
        known = set(cls.__dataclass_fields__)
        unknown = set(values) - known
        if unknown:
            raise UserError(f"{source}: the contract's log_mel settings hold unknown keys {sorted(unknown)}; "
                            f"known: {sorted(known)}.")
        return cls(**values)


def resample(samples, rate: int, target: int) -> np.ndarray:
    """Polyphase resampling (scipy) to ``target`` Hz, float32."""
    x = np.asarray(samples, np.float32)
    if rate == target:
        return x
    g = gcd(int(rate), int(target))
    from scipy.signal import resample_poly
    return resample_poly(x, target // g, rate // g).astype(np.float32)


def mel_filterbank(spec: LogMelSpec) -> np.ndarray:
    """(n_mels, n_fft // 2 + 1) triangular filters on the HTK mel scale."""
    mel = lambda f: 2595.0 * np.log10(1.0 + np.asarray(f) / 700.0)  # noqa: E731
    hz = lambda m: 700.0 * (10.0 ** (np.asarray(m) / 2595.0) - 1.0)  # noqa: E731
    edges = hz(np.linspace(mel(spec.fmin_hz), mel(spec.fmax_hz), spec.n_mels + 2))
    bins = np.fft.rfftfreq(spec.n_fft, 1.0 / spec.sample_rate)
    lower, centre, upper = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    rise = (bins[None] - lower) / (centre - lower)
    fall = (upper - bins[None]) / (upper - centre)
    weights = np.maximum(0.0, np.minimum(rise, fall))
    return (weights * (2.0 / (upper - lower))).astype(np.float32)


def log_mel(samples, rate: int, spec: LogMelSpec = LogMelSpec(), progress=SILENT) -> np.ndarray:
    """(n_mels, frames) float32 in dB; frame k is centred on sample k·hop at
    ``spec.sample_rate`` (the signal is reflected at both ends)."""
    x = resample(samples, rate, spec.sample_rate)
    pad = spec.n_fft // 2
    if x.size <= pad:
        raise UserError(f"The audio is too short for features: {x.size} samples at {spec.sample_rate} Hz.")
    x = np.pad(x, pad, mode="reflect")
    frames = 1 + (x.size - spec.n_fft) // spec.hop
    window = np.hanning(spec.n_fft + 1)[:-1].astype(np.float32)
    bank = mel_filterbank(spec)
    out = np.empty((spec.n_mels, frames), np.float32)
    for start in range(0, frames, BLOCK_FRAMES):
        stop = min(frames, start + BLOCK_FRAMES)
        idx = (np.arange(start, stop) * spec.hop)[:, None] + np.arange(spec.n_fft)[None]
        power = np.abs(np.fft.rfft(x[idx] * window, axis=1)) ** 2
        out[:, start:stop] = (10.0 * np.log10(power @ bank.T + 1e-10)).T
        progress.check()
        progress(stop / frames, "log-mel features")
    return out
