"""The shared ONNX runner: the contract is read, checked, and a model that
does not fit is refused with a message naming the mismatch."""
import numpy as np
import pytest

from street2gis.algorithms.progress import UserError
from street2gis.algorithms.model_contract import ModelContract
from street2gis.models.contract import attach_contract
from street2gis.algorithms.onnx_runner import OnnxModel

torch = pytest.importorskip("torch")


def _export(path, contract=None, in_ch=3):
    net = torch.nn.Conv2d(in_ch, 2, 1)
    torch.nn.init.constant_(net.weight, 1.0)
    torch.nn.init.constant_(net.bias, 0.0)
    torch.onnx.export(net, torch.zeros(1, in_ch, 8, 8), str(path), input_names=["image"],
                      output_names=["out"], dynamic_axes={"image": {0: "n"}, "out": {0: "n"}},
                      dynamo=False)
    if contract is not None:
        attach_contract(path, contract)
    return path


CONTRACT = ModelContract(
    task="street_depth",
    inputs=[{"name": "image", "shape": [-1, 3, 8, 8], "channels": ["r", "g", "b"],
             "normalisation": {"scale": 1 / 255, "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5]}}],
    outputs=[{"name": "out", "shape": [-1, 2, 8, 8], "meaning": "test"}], training_data="none")


def test_runs_in_batches_with_normalisation(tmp_path):
    model = OnnxModel(_export(tmp_path / "m.onnx", CONTRACT), task="street_depth")
    images = np.full((5, 8, 8, 3), 255, np.uint8)          # NHWC uint8 as read from disk
    out = model.run({"image": images}, batch_size=2)["out"]
    assert out.shape == (5, 2, 8, 8)
    np.testing.assert_allclose(out, 3.0, rtol=1e-6)         # three channels of (1 - 0.5) / 0.5


def test_refuses_a_model_without_contract(tmp_path):
    with pytest.raises(UserError, match="no Street2GIS model contract"):
        OnnxModel(_export(tmp_path / "bare.onnx"))


def test_refuses_the_wrong_task(tmp_path):
    with pytest.raises(UserError, match="'street_depth' model; this step needs a 'landmark"):
        OnnxModel(_export(tmp_path / "m.onnx", CONTRACT), task="landmark_segmentation")


def test_refuses_a_graph_that_does_not_match_its_contract(tmp_path):
    with pytest.raises(UserError, match="dimension 1 is 4 in the graph but 3"):
        OnnxModel(_export(tmp_path / "m4.onnx", CONTRACT, in_ch=4))


def test_refuses_input_of_the_wrong_size(tmp_path):
    model = OnnxModel(_export(tmp_path / "m.onnx", CONTRACT))
    with pytest.raises(UserError, match="needs 3 channels"):
        model.run({"image": np.zeros((1, 8, 8, 1))})
    with pytest.raises(UserError, match="needs size"):
        model.run({"image": np.zeros((1, 16, 16, 3))})


def test_not_an_onnx_file(tmp_path):
    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(UserError, match="not a loadable ONNX model"):
        OnnxModel(bad)


def test_refuses_a_contract_output_the_graph_lacks(tmp_path):
    renamed = ModelContract(task=CONTRACT.task, inputs=CONTRACT.inputs,
                            outputs=[{"name": "depth", "shape": [-1, 2, 8, 8], "meaning": "test"}])
    with pytest.raises(UserError, match=r"the contract names output 'depth' but the graph has \['out'\]"):
        OnnxModel(_export(tmp_path / "m.onnx", renamed))
