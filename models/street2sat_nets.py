"""Torch definitions of the street2sat models (training and export only),
sized to train in about 15 minutes on one CPU core.

* ``UNetGenerator``: pix2pix-style U-Net, street image 3x128x128 ->
  heading-aligned satellite view 3x64x64 (tanh). Encoder of stride-2 4x4
  convs (128 -> 4 px; 16-32-64-128-128 channels), decoder of nearest
  upsampling + 3x3 conv (cheaper than transposed convs, no checkerboard)
  with skip connections from the encoder level of the same size, dropout in
  the innermost decoder blocks as in pix2pix.
* ``PatchDiscriminator``: PatchGAN scaled to 64 px: the pair (street image
  resized to 64 px, satellite view) -> 8x8 real/fake logits (receptive field
  ~34 px).
* ``LandmarkUNet``: small U-Net, street image 3x128x128 -> a stride-2 stem,
  a three-level U-Net on the 64 px grid, logits of the landmark classes
  (0 = none) upsampled bilinearly to 128x128; with ``refine`` channels a
  full-resolution head (the input image and the upsampled decoder features,
  two 3x3 convs at 128 px) adds a correction to those logits, for landmarks
  of a few pixels (its last conv starts at zero: the coarse model unchanged).
"""
import torch
from torch import nn
import torch.nn.functional as F


def down(cin, cout, norm=True):
    layers = [nn.Conv2d(cin, cout, 4, 2, 1, bias=not norm)]
    if norm:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.LeakyReLU(0.2, inplace=True))
    return nn.Sequential(*layers)


class Up(nn.Module):
    def __init__(self, cin, cout, dropout=False):
        super().__init__()
        layers = [nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        if dropout:
            layers.append(nn.Dropout(0.3))
        self.conv = nn.Sequential(*layers)

    def forward(self, x):
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))


class UNetGenerator(nn.Module):
    def __init__(self, width=16):
        super().__init__()
        w = width
        self.d1 = down(3, w, norm=False)      # 64
        self.d2 = down(w, 2 * w)              # 32
        self.d3 = down(2 * w, 4 * w)          # 16
        self.d4 = down(4 * w, 8 * w)          # 8
        self.d5 = down(8 * w, 8 * w)          # 4
        self.u5 = Up(8 * w, 8 * w, dropout=True)       # 8
        self.u4 = Up(16 * w, 4 * w, dropout=True)      # 16
        self.u3 = Up(8 * w, 2 * w)                     # 32
        self.u2 = Up(4 * w, w)                         # 64
        self.out = nn.Sequential(nn.Conv2d(2 * w, 3, 3, 1, 1), nn.Tanh())

    def forward(self, x):
        e1 = self.d1(x)
        e2 = self.d2(e1)
        e3 = self.d3(e2)
        e4 = self.d4(e3)
        e5 = self.d5(e4)
        y = self.u5(e5)
        y = self.u4(torch.cat([y, e4], 1))
        y = self.u3(torch.cat([y, e3], 1))
        y = self.u2(torch.cat([y, e2], 1))
        return self.out(torch.cat([y, e1], 1))


class PatchDiscriminator(nn.Module):
    def __init__(self, width=32):
        super().__init__()
        w = width
        self.net = nn.Sequential(down(6, w, norm=False), down(w, 2 * w), down(2 * w, 4 * w),
                                 nn.Conv2d(4 * w, 1, 3, 1, 1))

    def forward(self, street, sat):
        small = F.interpolate(street, size=sat.shape[-2:], mode="area")
        return self.net(torch.cat([small, sat], 1))


def block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True), nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class LandmarkUNet(nn.Module):
    def __init__(self, classes, width=16, refine=0):
        super().__init__()
        w = width
        self.refine = None
        if refine:
            self.refine = nn.Sequential(nn.Conv2d(3 + w, refine, 3, 1, 1), nn.ReLU(inplace=True),
                                        nn.Conv2d(refine, refine, 3, 1, 1), nn.ReLU(inplace=True),
                                        nn.Conv2d(refine, classes, 1))
            nn.init.zeros_(self.refine[-1].weight)
            nn.init.zeros_(self.refine[-1].bias)
        self.stem = nn.Sequential(nn.Conv2d(3, w, 3, 2, 1, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True))
        self.e1 = block(w, w)            # 64
        self.e2 = block(w, 2 * w)        # 32
        self.e3 = block(2 * w, 4 * w)    # 16
        self.d2 = block(6 * w, 2 * w)    # 32
        self.d1 = block(3 * w, w)        # 64
        self.head = nn.Conv2d(w, classes, 1)

    def forward(self, x):
        e1 = self.e1(self.stem(x))
        e2 = self.e2(F.max_pool2d(e1, 2))
        e3 = self.e3(F.max_pool2d(e2, 2))
        y = self.d2(torch.cat([F.interpolate(e3, scale_factor=2.0, mode="nearest"), e2], 1))
        y = self.d1(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), e1], 1))
        out = F.interpolate(self.head(y), scale_factor=2.0, mode="bilinear", align_corners=False)
        if self.refine is not None:
            feat = F.interpolate(y, scale_factor=2.0, mode="bilinear", align_corners=False)
            out = out + self.refine(torch.cat([x, feat], 1))
        return out
