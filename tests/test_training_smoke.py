"""`make train` end to end in its quick mode, for one model: it trains for
real on simulated frames, exports ONNX with its contract, and the shared
runner loads and runs the result."""
import numpy as np
import pytest

pytest.importorskip("torch")


def test_quick_training_exports_a_model_the_runner_accepts(tmp_path):
    from street2gis.algorithms.onnx_runner import OnnxModel
    from street2gis.models.train_street_depth import main
    path = main(tmp_path, quick=True)
    model = OnnxModel(path, task="street_depth")
    spec = model.input_spec()
    h, w = spec["shape"][2:]
    out = model.run({spec["name"]: np.zeros((2, h, w, 3), np.uint8)})
    assert all(np.isfinite(v).all() and v.shape[0] == 2 for v in out.values())
    # The contract says what it was trained on: training seeds only (>= 1000).
    assert "seeds 1000" in model.contract.training_data
