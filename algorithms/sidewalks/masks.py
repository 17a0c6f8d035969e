"""Per-frame sidewalk masks: what is walkable, and the mask model of each
sensor (any ONNX model with the contract, algorithms/model_contract.py):

- task ``sidewalk_segmentation``; one input, NCHW, either ``image``
  (channels red, green, blue: a camera or the stereo camera's left image) or
  ``lidar`` (channels reflectivity, range_m: the LiDAR's own 64 x 1024
  image, reflectivity 0-255 and range in metres, 0 = no return); H and W
  free (-1: run at the image's own size) or fixed (the image is resized);
- one output with role ``walkable_logit``: (N, 1, H, W) logits (or
  ``activation`` "none" for probabilities) that the pixel is walkable;
- ``sensor``: which sensor's view the model was trained for (a key of the
  input entry: camera, stereo or lidar);
- ``classes``: {"0": "not_walkable", "1": "walkable"}; the input entry's
  ``walkable_classes`` names the class-table classes (algorithms/classes.py)
  that the model calls walkable;
- optional, in the output entry: ``decision_threshold``, the probability from
  which a pixel's mask is walkable (default 0.5; the trainer chooses it on
  the validation worlds). The map's fusion takes the probabilities.
"""
from __future__ import annotations

import numpy as np

from ..classes import CLASS_CODES
from ..onnx_runner import OnnxModel, shipped_model
from ..progress import UserError

TASK = "sidewalk_segmentation"
SENSORS = ("camera", "stereo", "lidar")
WALKABLE_CLASSES = ("sidewalk", "crosswalk")           # the class table's walkable surfaces
WALKABLE_CODES = tuple(CLASS_CODES[name] for name in WALKABLE_CLASSES)
MASK_CLASSES = {"0": "not_walkable", "1": "walkable"}
ACTIVATIONS = ("sigmoid", "none")


def shipped_name(sensor):
    return f"sidewalk_{sensor}.onnx"


def walkable(labels):
    """Class codes (any shape) -> bool: sidewalk or crosswalk."""
    return np.isin(labels, WALKABLE_CODES)


class SidewalkModel:
    """The mask model of one sensor; ``__call__`` gives walkable probabilities, by default the mean
    of the frame's and its mirror image's (``flip``, chosen with the models of 2026-12-19: on the
    validation world 1900 it raised the pooled Dice from 0.9803 / 0.9851 / 0.9053 to 0.9821 / 0.9895 /
    0.9061, camera / stereo / LiDAR, for twice the model time; docs/sidewalks.md has today's figures)."""

    def __init__(self, sensor, path=None, threads=None, flip=True):
        self.flip = flip
        if sensor not in SENSORS:
            raise UserError(f"SENSOR must be one of {', '.join(SENSORS)}, not {sensor!r}.")
        self.sensor = sensor
        self.model = OnnxModel(path or shipped_model(shipped_name(sensor)), task=TASK, threads=threads)
        name = self.model.path.name
        self.input = self.model.only_input("a sidewalk model")
        want = ["reflectivity", "range_m"] if sensor == "lidar" else ["red", "green", "blue"]
        if list(self.input.get("channels", [])) != want:
            raise UserError(f"{name}: a {sensor} sidewalk model's input has the channels {want}; its contract "
                            f"gives {self.input.get('channels')}.")
        trained = self.input.get("sensor")
        if trained is not None and trained != sensor:
            raise UserError(f"{name} was trained for the {trained} sensor, not for {sensor}; give a {sensor} "
                            "model (or leave the model empty for the shipped one).")
        shape = self.input.get("shape", [])
        if len(shape) != 4:
            raise UserError(f"{name}: the input shape must be [N, C, H, W]; the contract gives {shape}.")
        self.size = None if -1 in shape[2:] else (int(shape[3]), int(shape[2]))    # (w, h)
        self.output = self.model.output_spec("walkable_logit")
        self.activation = self.output.get("activation", "sigmoid")
        if self.activation not in ACTIVATIONS:
            raise UserError(f"{name}: output activation {self.activation!r} is not one of {ACTIVATIONS}.")
        try:
            self.threshold = float(self.output.get("decision_threshold", 0.5))
        except (TypeError, ValueError):
            self.threshold = float("nan")
        if not 0.0 < self.threshold < 1.0:
            raise UserError(f"{name}: the output's decision_threshold must be a probability between 0 and 1, "
                            f"not {self.output.get('decision_threshold')!r}.")

    @property
    def name(self):
        return self.model.path.name

    def __call__(self, batch):
        """(n, h, w, 3) uint8 images, or (n, 2, h, w) LiDAR images -> (n, h, w) float32 probabilities."""
        import cv2
        batch = np.asarray(batch)
        if self.sensor == "lidar":
            batch = np.moveaxis(batch, 1, -1)               # (n, h, w, 2): resize per channel
        h, w = batch.shape[1:3]
        if self.size is not None and (w, h) != self.size:
            batch = np.stack([cv2.resize(b.astype(np.float32), self.size, interpolation=cv2.INTER_AREA)
                              for b in batch])
        y = self._probabilities(batch)
        if self.flip:       # mirrored left-right (for the LiDAR: the azimuth reversed)
            y = 0.5 * (y + self._probabilities(np.ascontiguousarray(batch[:, :, ::-1]))[:, :, ::-1])
        if y.shape[1:] != (h, w):
            y = np.stack([cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) for p in y])
        return y

    def mask(self, probabilities):
        """Walkable probabilities -> the mask (bool) at the model's decision threshold."""
        return np.asarray(probabilities) >= self.threshold

    def _probabilities(self, batch):
        y = self.model.run({self.input["name"]: batch}, batch_size=4)[self.output["name"]]
        if y.ndim != 4 or y.shape[1] != 1:
            raise UserError(f"{self.name}: the walkable output must be (N, 1, H, W), it gave {y.shape}.")
        y = y[:, 0].astype(np.float32)
        if self.activation == "sigmoid":
            y = 1.0 / (1.0 + np.exp(-np.clip(y, -30, 30)))
        return y
