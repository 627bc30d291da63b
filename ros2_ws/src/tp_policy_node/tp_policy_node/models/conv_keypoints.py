"""A shallow convolutional keypoint encoder: the per-camera image encoder that fits two CPU cores.

Levine et al.'s visuomotor network (2016): a few convolutions at (nearly) the input's resolution, then a spatial
softmax whose keypoints are expected pixel coordinates. The ResNet-18 trunk (resnet.py) divides the image by 32:
at the cpu preset's 44x44 crop its spatial softmax sees a 2x2 map, where the mug and the coaster are a fraction of
a cell. Here the total stride is the product of `strides` (default 2), so a 64x112 front view ends at a 32x56 map
and each keypoint can sit on a 2-3 pixel object. GroupNorm as in resnet.py; the same head (SpatialSoftmax + a
linear projection) and the same interface as ResNetImageEncoder, so the observation encoder, the ONNX export and
the backends take either.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from tp_policy_node.models.resnet import KeypointImageEncoder, group_norm


class ConvKeypointTrunk(nn.Module):
    """(B, 3, h, w) -> (B, channels[-1], h / prod(strides), w / prod(strides)): a 5x5 convolution, then 3x3 ones."""

    def __init__(self, channels: Sequence[int] = (16, 32, 32), strides: Sequence[int] = (2, 1, 1)):
        super().__init__()
        if not channels or len(channels) != len(strides):
            raise ValueError(f"conv trunk: channels {list(channels)} and strides {list(strides)} must pair up")
        layers: list[nn.Module] = []
        ch = 3
        for i, (out, stride) in enumerate(zip(channels, strides)):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(ch, out, k, stride, k // 2, bias=False), group_norm(out), nn.ReLU(inplace=True)]
            ch = out
        self.layers = nn.Sequential(*layers)
        self.out_channels = ch
        self.stride = 1
        for s in strides:
            self.stride *= s

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


class ConvKeypointEncoder(KeypointImageEncoder):
    """The shallow trunk with the keypoint head (resnet.py's KeypointImageEncoder)."""

    def __init__(self, channels: Sequence[int] = (16, 32, 32), strides: Sequence[int] = (2, 1, 1),
                 num_keypoints: int = 32, out_dim: int = 64):
        super().__init__(ConvKeypointTrunk(channels, strides), num_keypoints, out_dim)
