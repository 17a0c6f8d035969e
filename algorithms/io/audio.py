"""WAV audio (scipy.io.wavfile: PCM 8/16/24/32-bit and float)."""
from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..progress import UserError
from .base import ReadReport


@dataclass
class AudioRead:
    path: str
    rate: int
    samples: np.ndarray      # float32 mono, [-1, 1]
    channels: int
    report: ReadReport

    @property
    def duration_s(self) -> float:
        return len(self.samples) / float(self.rate)


def read_wav(path, mono: bool = True) -> AudioRead:
    from scipy.io import wavfile

    path = Path(path)
    if not path.is_file():
        raise UserError(f"WAV file {path} does not exist.")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", wavfile.WavFileWarning)   # a cut file: counted below
            rate, data = wavfile.read(str(path), mmap=False)
    except (ValueError, EOFError, OSError, UnboundLocalError, MemoryError, struct.error) as err:
        # scipy raises UnboundLocalError on some broken chunk headers
        raise UserError(f"{path} is not a readable WAV file ({type(err).__name__}: {err}): "
                        "re-export it as PCM WAV.") from err
    if data.ndim not in (1, 2) or rate <= 0:
        raise UserError(f"{path} is not a readable WAV file: {data.ndim}-D samples at {rate} Hz.")
    channels = 1 if data.ndim == 1 else data.shape[1]
    if np.issubdtype(data.dtype, np.integer):
        if data.dtype == np.uint8:
            x = (data.astype(np.float32) - 128.0) / 128.0
        else:
            x = data.astype(np.float32) / float(np.iinfo(data.dtype).max)
    else:
        x = np.nan_to_num(data.astype(np.float32), nan=0.0, posinf=1.0, neginf=-1.0)
    if mono and x.ndim == 2:
        x = x.mean(axis=1)
    report = ReadReport(source=str(path), kind="wav", records=len(x))
    report.note(f"{rate} Hz, {channels} channel(s), {len(x) / rate:.2f} s, {data.dtype}")
    if len(x) == 0:
        raise UserError(f"WAV file {path} holds no samples.")
    return AudioRead(str(path), int(rate), x, channels, report)
