"""Torch modules initialised from an exported ONNX model, so that fine-tuning
starts from any model that carries the contract (the shipped ones have no
torch checkpoint). The exporter folds each BatchNorm into the convolution
before it; the fold is put back as a BatchNorm that passes values through
(scale 1, mean 0, variance 1 - eps) with the folded bias, and fine-tuning keeps
the norms in eval mode, so the module computes what the ONNX model computes.
Convolutions are matched in the order the module runs them."""
from __future__ import annotations

import numpy as np

from ..algorithms.progress import UserError


def _conv_order(module, example_inputs):
    """The module's Conv2d layers in the order a forward pass calls them, each with
    the BatchNorm2d that follows it in its Sequential (or None)."""
    import torch
    from torch import nn
    following = {}
    for seq in module.modules():
        if isinstance(seq, nn.Sequential):
            layers = list(seq)
            for a, b in zip(layers, layers[1:] + [None]):
                if isinstance(a, nn.Conv2d):
                    following[a] = b if isinstance(b, nn.BatchNorm2d) else None
    order = []
    hooks = [m.register_forward_hook(lambda m, i, o: order.append(m))
             for m in module.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            module.eval()(*example_inputs)
    finally:
        for h in hooks:
            h.remove()
    return [(conv, following.get(conv)) for conv in order]


def load_onnx_weights(module, onnx_path, example_inputs):
    """Copy the convolution weights of ``onnx_path`` into ``module`` (same architecture);
    a model of another architecture is refused with the layer that differs."""
    import onnx
    import torch
    from onnx import numpy_helper
    graph = onnx.load(str(onnx_path)).graph
    init = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    layers = _conv_order(module, example_inputs)
    if len(convs) != len(layers):
        raise UserError(f"{onnx_path}: {len(convs)} convolutions; the network fine-tuning trains has "
                        f"{len(layers)}. Fine-tune a model of the shipped architecture.")
    with torch.no_grad():
        for n, (node, (conv, norm)) in enumerate(zip(convs, layers)):
            weight = init.get(node.input[1])
            if weight is None or tuple(weight.shape) != tuple(conv.weight.shape):
                raise UserError(f"{onnx_path}: convolution {n} has weights of shape "
                                f"{None if weight is None else weight.shape}; the network's is "
                                f"{tuple(conv.weight.shape)}. Fine-tune a model of the shipped architecture.")
            bias = init[node.input[2]] if len(node.input) > 2 else np.zeros(weight.shape[0], np.float32)
            conv.weight.copy_(torch.from_numpy(weight.copy()))
            if norm is not None:
                norm.weight.fill_(1.0)
                norm.running_mean.zero_()
                norm.running_var.fill_(1.0 - norm.eps)
                norm.bias.copy_(torch.from_numpy(bias.copy()))
            elif conv.bias is not None:
                conv.bias.copy_(torch.from_numpy(bias.copy()))
    return module


def freeze_norms(module):
    """BatchNorm layers in eval mode (fixed statistics) within a training step: the
    few, correlated tiles of one user's ride would skew batch statistics."""
    from torch import nn
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
