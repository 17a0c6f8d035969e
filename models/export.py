"""The one ONNX exporter of the trainers: a torch module to an ONNX file that
carries its contract (models/contract.py), written under a temporary name and
renamed only once complete (algorithms/atomic.py). Input and output names are
the contract's."""
from __future__ import annotations

from pathlib import Path

from ..algorithms.atomic import atomic_path
from .contract import attach_contract

OPSET = 17


def export_onnx(model, *, example_inputs, path, contract, dynamic_hw=False):
    """Export ``model`` (eval mode) traced on ``example_inputs`` to ``path``.
    The batch dimension is free; with ``dynamic_hw`` height and width too."""
    import torch
    model.eval()
    names = [spec["name"] for spec in contract.inputs + contract.outputs]
    free = {0: "batch", 2: "height", 3: "width"} if dynamic_hw else {0: "batch"}
    with atomic_path(path) as tmp:
        torch.onnx.export(model, tuple(example_inputs), str(tmp),
                          input_names=[spec["name"] for spec in contract.inputs],
                          output_names=[spec["name"] for spec in contract.outputs],
                          dynamic_axes={name: dict(free) for name in names}, opset_version=OPSET, dynamo=False)
        attach_contract(tmp, contract)
    return Path(path)
