"""Export side of the model contract: writing it into an ONNX file. The
contract itself, and the reading of it, live in algorithms/model_contract.py."""
from __future__ import annotations

from ..algorithms.atomic import atomic_path


def attach_contract(onnx_path, contract):
    """Write ``contract`` into an ONNX file's metadata_props (needs onnx),
    replacing what was there; the graph is kept as it is."""
    import onnx
    model = onnx.load(str(onnx_path))
    del model.metadata_props[:]
    for key, value in contract.to_metadata().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    with atomic_path(onnx_path) as tmp:
        onnx.save(model, str(tmp))
