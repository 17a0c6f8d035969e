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

Optional keys of an input or output entry, read by the step that uses it
(a step finds its outputs by ``role``; the names are the model's own):
  role                 what the step takes the output for, e.g. "class_logits",
                       "elevation", "class_group_logits"
  scale, unit          the array holds the quantity / ``scale`` in ``unit``
                       (quantity = value x scale; default 1)
  channel_classes      for a "class_group_logits" output: per channel, the names
                       (algorithms/classes.py) of the classes it scores; a channel
                       of several classes is shared among them by the cross-view
                       probabilities, an empty one scores none
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from .classes import codes_from_contract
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


def class_table_differences(classes, table):
    """What differs between a contract's ``{"code": "name"}`` classes and the
    class table ``{code: name}``, as text ("" when they are the same)."""
    theirs = codes_from_contract(classes)
    differences = [f"code {code} is {theirs[code]!r} there, {table[code]!r} in the table"
                   for code in sorted(set(theirs) & set(table)) if theirs[code] != table[code]]
    differences += [f"code {code} ({table[code]!r}) is missing" for code in sorted(set(table) - set(theirs))]
    differences += [f"code {code} ({theirs[code]!r}) is not in the table" for code in sorted(set(theirs) - set(table))]
    return "; ".join(differences)

