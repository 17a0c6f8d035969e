"""The sound event classifier, any ONNX model that carries the contract
(algorithms/model_contract.py) with task ``audio_event_classification``:

- one input, either ``log_mel`` features, shape [-1, 1, n_mels, frames], with
  a ``log_mel`` entry (LogMelSpec's fields) and a ``window`` entry
  (``start_s``: where the window starts against the onset; ``reference``:
  ``window_peak`` (dB below the window's loudest cell, floored at
  ``floor_db``) or ``absolute``), normalised by the contract's mean/std;
- or a ``waveform``, shape [-1, samples], with a ``waveform`` entry
  (``sample_rate``, ``start_s``): the raw clip in [-1, 1] (a YAMNet-style export);
- one output with role ``class_logits`` (``activation``: ``softmax``, the
  default, ``sigmoid`` or ``none`` for scores that are already probabilities);
- ``classes``: {"code": "name"} for every output channel, codes 0..N-1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..onnx_runner import OnnxModel, shipped_model, softmax
from ..progress import SILENT, UserError
from .features import LogMelSpec, log_mel, resample

TASK = "audio_event_classification"
SHIPPED_MODEL = "audio_events.onnx"
ACTIVATIONS = ("softmax", "sigmoid", "none")


@dataclass
class Window:
    start_s: float = -0.1
    reference: str = "window_peak"
    floor_db: float = 80.0


def window_features(mel_db: np.ndarray, onset_frames, frames: int, start_frames: int,
                    window: Window) -> np.ndarray:
    """(N, 1, n_mels, frames) windows of a spectrogram, starting ``start_frames``
    from each onset (edge frames repeated past the ends)."""
    n_mels, total = mel_db.shape
    idx = np.asarray(onset_frames, int)[:, None] + start_frames + np.arange(frames)[None]
    out = mel_db[:, np.clip(idx, 0, total - 1)].transpose(1, 0, 2)
    if window.reference == "window_peak":
        out = np.maximum(out - out.max(axis=(1, 2), keepdims=True), -window.floor_db)
    return out[:, None].astype(np.float32)


class AudioEventClassifier:
    def __init__(self, path=None, threads=None):
        self.model = OnnxModel(path or shipped_model(SHIPPED_MODEL), task=TASK, threads=threads)
        name = self.model.path.name
        contract = self.model.contract
        self.input = self.model.only_input("an audio event classifier")
        self.output = self.model.output_spec("class_logits")
        self.activation = self.output.get("activation", "softmax")
        if self.activation not in ACTIVATIONS:
            raise UserError(f"{name}: output activation {self.activation!r} is not one of {ACTIVATIONS}.")
        codes = sorted(int(c) for c in contract.classes)
        if not codes or codes != list(range(len(codes))):
            raise UserError(f"{name}: the contract's classes must give a name to every output channel, "
                            f"codes 0..N-1; it has {sorted(contract.classes) or 'none'}.")
        self.classes = [str(contract.classes[str(c)] if str(c) in contract.classes else contract.classes[c])
                        for c in codes]
        shape = self.input["shape"]
        if "log_mel" in self.input:
            if len(shape) != 4 or shape[1] != 1 or shape[3] in (-1, None):
                raise UserError(f"{name}: a log_mel input has shape [-1, 1, n_mels, frames] with a fixed "
                                f"frame count; the contract gives {shape}.")
            self.spec = LogMelSpec.from_dict(self.input["log_mel"], source=name)
            if shape[2] != self.spec.n_mels:
                raise UserError(f"{name}: input shape {shape} has {shape[2]} mel bands, its log_mel "
                                f"settings {self.spec.n_mels}.")
            try:
                self.window = Window(**self.input.get("window", {}))
            except TypeError as err:
                raise UserError(f"{name}: the contract's window settings do not fit ({err}).") from err
            if self.window.reference not in ("window_peak", "absolute"):
                raise UserError(f"{name}: window reference {self.window.reference!r} is not "
                                "'window_peak' or 'absolute'.")
            self.kind = "log_mel"
        elif "waveform" in self.input:
            if len(shape) != 2 or shape[1] in (-1, None):
                raise UserError(f"{name}: a waveform input has shape [-1, samples]; the contract gives {shape}.")
            self.waveform = dict(self.input["waveform"])
            self.kind = "waveform"
        else:
            raise UserError(f"{name}: the input '{self.input['name']}' says neither 'log_mel' nor "
                            "'waveform' (see docs/audio.md).")

    def _probabilities(self, logits):
        logits = logits.reshape(len(logits), -1)
        if logits.shape[1] != len(self.classes):
            raise UserError(f"{self.model.path.name}: the model gives {logits.shape[1]} scores, its "
                            f"contract names {len(self.classes)} classes.")
        if self.activation == "softmax":
            return softmax(logits, axis=1)
        if self.activation == "sigmoid":
            return 1.0 / (1.0 + np.exp(-logits))
        return logits

    def classify(self, samples, rate: int, onsets_s, mel_db=None, progress=SILENT) -> np.ndarray:
        """(N, classes) probabilities of the events starting at ``onsets_s``.
        ``mel_db``: the track's log-mel if already computed with this model's settings."""
        onsets_s = np.asarray(onsets_s, float)
        if onsets_s.size == 0:
            return np.zeros((0, len(self.classes)), np.float32)
        if self.kind == "log_mel":
            if mel_db is None:
                mel_db = log_mel(samples, rate, self.spec, progress=progress.sub(0.0, 0.8))
            x = window_features(mel_db, np.round(onsets_s / self.spec.hop_s), self.input["shape"][3],
                                int(round(self.window.start_s / self.spec.hop_s)), self.window)
            out = self.model.run({self.input["name"]: x}, batch_size=32)
        else:
            target = int(self.waveform.get("sample_rate", 16000))
            x = resample(samples, rate, target)
            n = self.input["shape"][1]
            start = np.round((onsets_s + float(self.waveform.get("start_s", 0.0))) * target).astype(int)
            idx = np.clip(start[:, None] + np.arange(n)[None], 0, x.size - 1)
            out = self.model.run({self.input["name"]: x[idx]}, batch_size=32, normalise=False)
        progress(1.0, "classified")
        return self._probabilities(out[self.output["name"]])
