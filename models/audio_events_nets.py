"""The sound event classifier's network: a small CNN over a log-mel window
(1 x 64 mel bands x 128 frames; the first convolution strides by 2, which
keeps training inside its budget on two cores), global mean and max pooling
over time and frequency, one linear layer of class logits."""
from __future__ import annotations

import torch
from torch import nn


def _block(c_in, c_out, stride=1):
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True))


class AudioEventNet(nn.Module):
    def __init__(self, n_classes: int, width: int = 12):
        super().__init__()
        self.features = nn.Sequential(
            _block(1, width, stride=2),
            _block(width, 2 * width), nn.MaxPool2d(2),
            _block(2 * width, 4 * width), nn.MaxPool2d(2),
            _block(4 * width, 4 * width))
        self.dropout = nn.Dropout(0.2)
        self.head = nn.Linear(8 * width, n_classes)

    def forward(self, x):
        f = self.features(x)
        pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
        return self.head(self.dropout(pooled))
