"""The sidewalk mask net (training and export only): the small U-Net of
models/street2gis_nets.py, optionally on the input pooled 2x2 with its logit
upsampled back to the input's size inside the graph (same contract: any H, W in,
the same H, W out)."""
import torch.nn.functional as F
from torch import nn

from .street2gis_nets import UNet


class SidewalkNet(nn.Module):
    def __init__(self, cin, widths, half=False):
        super().__init__()
        self.net = UNet(cin, 1, widths)
        self.half = half

    def forward(self, x):
        if not self.half:
            return self.net(x)
        y = self.net(F.avg_pool2d(x, 2, ceil_mode=True))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
