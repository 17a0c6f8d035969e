"""The one image reader of the pipeline: OpenCV decodes, the result is RGB."""
from __future__ import annotations

import numpy as np

from ..progress import UserError


def read_rgb(path, size=None, skip_bad=False):
    """An image file -> uint8 RGB (h, w, 3), resized to (size, size) when
    ``size`` is given. A file that is missing or does not decode raises
    UserError naming it, or gives None with ``skip_bad`` (steps that count
    and skip undecodable frames)."""
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        if skip_bad:
            return None
        raise UserError(f"Cannot read the image {path}: it is missing or does not decode.")
    img = img[:, :, ::-1]
    if size is not None and (img.shape[0] != size or img.shape[1] != size):
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)
