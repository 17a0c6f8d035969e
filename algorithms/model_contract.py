"""The model contract (DESIGN.md contract 5), stored in an ONNX file's
``metadata_props`` so any user model that carries it can replace ours.

Keys (all strings; lists and dicts as JSON):
  street2gis_contract  contract version ("1")
  task                 e.g. "street_depth", "street_to_satellite", "landmark_segmentation",
                       "cross_view_segmentation"
  inputs               [{"name", "shape" (with -1 for free dims, NCHW), "channels": [..],
                         "normalisation": {"mean": [..], "std": [..], "scale": 1/255}}]
  outputs              [{"name", "shape", "meaning"}]
  classes              {"code": "name"} where the output is a class map (optional)
  training_data        free text: what it was trained on
  version              model version
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from .progress import UserError

CONTRACT_VERSION = "1"


@dataclass
class ModelContract:
    task: str
    inputs: list
    outputs: list
    classes: dict = field(default_factory=dict)
    training_data: str = ""
    version: str = "0"

    def to_metadata(self):
        return {"street2gis_contract": CONTRACT_VERSION, "task": self.task,
                "inputs": json.dumps(self.inputs), "outputs": json.dumps(self.outputs),
                "classes": json.dumps(self.classes), "training_data": self.training_data,
                "version": str(self.version)}

    @classmethod
    def from_metadata(cls, meta, source="model"):
        if meta.get("street2gis_contract") != CONTRACT_VERSION:
            raise UserError(
                f"{source} carries no Street2GIS model contract (metadata_props "
                f"'street2gis_contract' = {meta.get('street2gis_contract')!r}, expected "
                f"{CONTRACT_VERSION!r}). Export it with models/contract.py's attach_contract(); see docs/models.md.")
        try:
            return cls(task=meta["task"], inputs=json.loads(meta["inputs"]),
                       outputs=json.loads(meta["outputs"]), classes=json.loads(meta.get("classes", "{}")),
                       training_data=meta.get("training_data", ""), version=meta.get("version", "0"))
        except (KeyError, ValueError) as err:
            raise UserError(f"{source} has a damaged model contract ({err}); see docs/models.md.") from err

