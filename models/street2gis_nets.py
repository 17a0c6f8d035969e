"""Torch definitions of the Street2GIS models (training and export only).

- ``UNet``: a small U-Net (3x3 conv + BN + ReLU, max-pool down, bilinear up,
  skip concatenation), used for the monocular street depth and as the
  cross-view segmentation backbone.
- ``CrossView``: UNet over [satellite RGB, projected street view] with two
  heads: class logits (codes 0-5) and surface elevation (m).
- ``FeatureNet``: the CrossMLP2/3 counterparts, satellite RGB + class
  probabilities + elevation -> road/sidewalk and building/vegetation logits.
"""
import torch
from torch import nn
import torch.nn.functional as F


def _block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class UNet(nn.Module):
    def __init__(self, cin, cout, widths=(16, 32, 48, 64)):
        super().__init__()
        self.down = nn.ModuleList()
        c = cin
        for w in widths:
            self.down.append(_block(c, w))
            c = w
        self.up = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.up.append(_block(c + w, w))
            c = w
        self.head = nn.Conv2d(c, cout, 1)
        self.out_channels = c

    def features(self, x):
        skips = []
        for i, block in enumerate(self.down):
            if i:
                x = F.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], 1))
        return x

    def forward(self, x):
        return self.head(self.features(x))


class StreetDepth(nn.Module):
    """RGB (normalised) -> log depth (m), same size."""
    def __init__(self):
        super().__init__()
        self.net = UNet(3, 1, (8, 16, 32, 48, 64))

    def forward(self, image):
        return self.net(image)


class CrossView(nn.Module):
    def __init__(self, cin=9, classes=6):
        super().__init__()
        self.net = UNet(cin, classes, (16, 24, 32, 48))
        self.elev = nn.Conv2d(self.net.out_channels, 1, 1)

    def forward(self, satellite, street):
        f = self.net.features(torch.cat([satellite, street], 1))
        return self.net.head(f), self.elev(f)


class FeatureNet(nn.Module):
    """[satellite RGB 3, class probabilities 6, elevation 1] -> two 3-way maps."""
    def __init__(self, width=12):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(10, width, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=2, dilation=2), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=4, dilation=4), nn.ReLU(inplace=True))
        self.road_sidewalk = nn.Conv2d(width, 3, 1)
        self.building_vegetation = nn.Conv2d(width, 3, 1)

    def forward(self, satellite, classes, elevation):
        f = self.body(torch.cat([satellite, classes, elevation], 1))
        return self.road_sidewalk(f), self.building_vegetation(f)
