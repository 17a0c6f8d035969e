"""The two street2sat models through the shared ONNX runner: the generator
(street image -> heading-aligned satellite view) and the landmark
segmentation model (street image -> landmark class map)."""
from __future__ import annotations

import numpy as np

from ..onnx_runner import OnnxModel, shipped_model, softmax
from ..progress import UserError
from .landmarks import MAP_PX, fit_images, fit_maps
from .views import VIEW_AHEAD_M, VIEW_PX, VIEW_SIDE_M

GENERATOR_TASK = "street_to_satellite"
LANDMARK_TASK = "landmark_segmentation"
GENERATOR_FILE = "street2sat_generator.onnx"
LANDMARK_FILE = "landmark_segmentation.onnx"


def _model(path, default, task):
    return OnnxModel(path or shipped_model(default), task=task)


class Generator:
    def __init__(self, path=None):
        self.model = _model(path, GENERATOR_FILE, GENERATOR_TASK)
        spec = self.model.contract.outputs[0]
        view = spec.get("view", {})
        self.px = int(view.get("px", spec["shape"][-1] if spec["shape"][-1] > 0 else VIEW_PX))
        self.side_m = float(view.get("side_m", VIEW_SIDE_M))
        self.ahead_m = float(view.get("ahead_m", VIEW_AHEAD_M))
        self.input_px = self.model.input_spec()["shape"][-1]
        shape = spec["shape"]
        if len(shape) != 4 or shape[1] != 3:
            raise UserError(f"{self.model.path.name}: a generator must output N x 3 x H x W RGB views, "
                            f"its contract says {shape}.")

    def info(self):
        c = self.model.contract
        return {"file": self.model.path.name, "task": c.task, "version": c.version,
                "training_data": c.training_data, "view": {"px": self.px, "side_m": self.side_m,
                                                           "ahead_m": self.ahead_m}}

    def __call__(self, street_u8):
        """(N, H, W, 3) uint8 street images at the model's input size -> (N, px, px, 3) uint8."""
        out = self.model.run({self.model.input_spec()["name"]: street_u8}, batch_size=16)
        views = out[self.model.contract.outputs[0]["name"]]
        return np.clip((np.moveaxis(views, 1, -1) + 1.0) * 127.5, 0, 255).astype(np.uint8)


class LandmarkModel:
    """The landmark segmentation model. ``flip``: probabilities are the mean of the image's and
    its mirror image's (flipped back), for twice the model time: the landmark instances use it
    (``landmarks.INSTANCE_FLIP``); the localizer, which reads only the classes a frame sees, does
    not (docs/models.md)."""

    def __init__(self, path=None, flip=False):
        self.flip = flip
        self.model = _model(path, LANDMARK_FILE, LANDMARK_TASK)
        self.classes = {int(k): v for k, v in self.model.contract.classes.items()}
        if not self.classes:
            raise UserError(f"{self.model.path.name}: a landmark model's contract must list its classes.")
        self.input_px = self.model.input_spec()["shape"][-1]

    def info(self):
        c = self.model.contract
        return {"file": self.model.path.name, "task": c.task, "version": c.version,
                "classes": {str(k): v for k, v in self.classes.items()}}

    # The model's input size is its own (its contract's ``input_px``: 128 or 256 px); every
    # consumer passes street images of any square size and gets maps at ``px`` (MAP_PX, the
    # size landmarks_seen and the metric judge): fit_images to the input, fit_maps back.
    def logits(self, street_u8):
        """(N, H, W, 3) uint8, any size -> (N, classes, input_px, input_px) float32 logits."""
        out = self.model.run({self.model.input_spec()["name"]: fit_images(street_u8, self.input_px)},
                             batch_size=16)
        return out[self.model.contract.outputs[0]["name"]]

    def probabilities(self, street_u8, px=MAP_PX):
        """(N, H, W, 3) uint8 -> (N, classes, px, px) softmax probabilities."""
        p = softmax(self.logits(street_u8), axis=1)
        if self.flip:
            mirrored = np.ascontiguousarray(np.asarray(street_u8)[:, :, ::-1])
            p = 0.5 * (p + softmax(self.logits(mirrored), axis=1)[:, :, :, ::-1])
        return fit_maps(p, px)

    def __call__(self, street_u8, px=MAP_PX):
        """(N, H, W, 3) uint8 -> (N, px, px) uint8 class maps."""
        if self.input_px == px and not self.flip:
            return self.logits(street_u8).argmax(1).astype(np.uint8)
        return self.probabilities(street_u8, px).argmax(1).astype(np.uint8)
