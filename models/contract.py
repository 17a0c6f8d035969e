"""Export side of the model contract: writing it into an exported ONNX file.
The contract itself, and the reading of it, live in algorithms/model_contract.py."""
from __future__ import annotations


def attach_contract(onnx_path, contract):
    """Write ``contract`` into an exported ONNX file's metadata_props (needs onnx)."""
    import onnx
    model = onnx.load(str(onnx_path))
    del model.metadata_props[:]
    for key, value in contract.to_metadata().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(onnx_path))
