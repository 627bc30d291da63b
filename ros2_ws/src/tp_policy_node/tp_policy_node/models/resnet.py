"""ResNet-18 with GroupNorm and a spatial-softmax head: the per-camera image encoder.

The trunk is torchvision's resnet18 layout (7x7 stem, max-pool, four stages of two BasicBlocks) rebuilt here
because torchvision does not install beside this torch; BatchNorm is replaced by GroupNorm (Diffusion Policy:
batch statistics and EMA do not mix, and GroupNorm keeps DDP identical to one process on the combined batch).
`width` scales every stage (64 = the real ResNet-18; the CPU preset uses a narrow one). The head is a spatial
softmax (Finn et al. 2016) giving 2 coordinates per keypoint, then a linear projection, as in robomimic's
VisualCore that Diffusion Policy uses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def group_norm(channels: int) -> nn.GroupNorm:
    # Diffusion Policy's replace_bn_with_gn: channels // 16 groups (at least one).
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (ResNet-18/34 block)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), group_norm(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + identity)


class ResNet18Trunk(nn.Module):
    """ResNet-18 convolutional trunk (no pooling, no classifier): (B, 3, h, w) -> (B, 8*width, h/32, w/32)."""

    def __init__(self, width: int = 64, stages: int = 4):
        super().__init__()
        if not 1 <= stages <= 4:
            raise ValueError(f"stages must be 1..4, got {stages}")
        self.stem = nn.Sequential(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), group_norm(width), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1)
        )
        layers, ch = [], width
        for i in range(stages):
            out = width * 2**i
            stride = 1 if i == 0 else 2
            layers += [BasicBlock(ch, out, stride), BasicBlock(out, out, 1)]
            ch = out
        self.layers = nn.Sequential(*layers)
        self.out_channels = ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(self.stem(x))


class SpatialSoftmax(nn.Module):
    """Keypoints as the softmax-weighted mean pixel coordinate of each feature map (in [-1, 1])."""

    def __init__(self, in_channels: int, num_keypoints: int = 32, temperature: float = 1.0):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, 1)
        self.temperature = temperature
        self.num_keypoints = num_keypoints

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        b, _, h, w = feat.shape
        logits = self.keypoints(feat).flatten(2) / self.temperature  # (B, K, h*w)
        attention = torch.softmax(logits, dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=feat.device, dtype=feat.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=feat.device, dtype=feat.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        ex = (attention * grid_x.reshape(1, 1, -1)).sum(-1)
        ey = (attention * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.stack([ex, ey], dim=-1).reshape(b, 2 * self.num_keypoints)


class KeypointImageEncoder(nn.Module):
    """One camera: a convolutional trunk, a spatial softmax over its map and a linear projection; uint8-range image
    (already cropped, float) -> feature vector of `out_dim`. The trunks: ResNet18Trunk here, conv_keypoints.py's."""

    def __init__(self, trunk: nn.Module, num_keypoints: int = 32, out_dim: int = 64):
        super().__init__()
        self.trunk = trunk
        self.pool = SpatialSoftmax(self.trunk.out_channels, num_keypoints)
        self.proj = nn.Linear(2 * num_keypoints, out_dim)
        self.out_dim = out_dim
        # oneDNN convolutions run ~15% faster on CPU in channels-last layout (measured); values are unchanged.
        self.trunk.to(memory_format=torch.channels_last)

    def keypoints(self, image: torch.Tensor) -> torch.Tensor:
        """image: (B, 3, h, w) float in [0, 1] -> the spatial softmax's keypoints (B, 2K) in [-1, 1]."""
        x = ((image - 0.5) / 0.5).contiguous(memory_format=torch.channels_last)
        return self.pool(self.trunk(x))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """image: (B, 3, h, w) float in [0, 1] -> (B, out_dim)."""
        return self.proj(self.keypoints(image))


class ResNetImageEncoder(KeypointImageEncoder):
    """The ResNet-18 trunk (GroupNorm) with the keypoint head."""

    def __init__(self, width: int = 64, stages: int = 4, num_keypoints: int = 32, out_dim: int = 64):
        super().__init__(ResNet18Trunk(width, stages), num_keypoints, out_dim)
