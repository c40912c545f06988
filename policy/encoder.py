"""Observation encoders: ResNet-18 with GroupNorm and a spatial-softmax head, one per camera.

Written here because torchvision does not import beside the CPU torch build. The layout follows the
standard ResNet-18 (7x7 stem, max-pool, four stages of two basic blocks), minus the global pool and
the classifier; every BatchNorm is a GroupNorm with channels // 16 groups (as robomimic and Diffusion
Policy do). The head is robomimic's spatial softmax: a 1x1 conv to K keypoint maps, a softmax over
each map, the expected (x, y) of each keypoint (2K numbers), then a linear layer to `feature_dim`.
With width 64, K = 32 and feature_dim = 64 one camera has 11.20M parameters, two 22.39M.
`stride=16` keeps the last stage at the third stage's resolution (its first block does not
downsample): the same weights, 7x7 keypoint maps from a 112x112 crop instead of 4x4.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..envs.spec import image_key


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _gn(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _gn(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _gn(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class ResNet18Trunk(nn.Module):
    """ResNet-18 convolutional trunk (no pooling head); output stride 32 (or 16)."""

    def __init__(self, width: int = 64, stride: int = 32):
        super().__init__()
        if stride not in (16, 32):
            raise ValueError(f"ResNet-18 output stride must be 16 or 32, got {stride}")
        w = [width, 2 * width, 4 * width, 8 * width]
        self.stem = nn.Sequential(nn.Conv2d(3, w[0], 7, 2, 3, bias=False), _gn(w[0]), nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        stages, c_in = [], w[0]
        for i, c in enumerate(w):
            first = 1 if i == 0 or (i == 3 and stride == 16) else 2
            stages.append(nn.Sequential(BasicBlock(c_in, c, first), BasicBlock(c, c, 1)))
            c_in = c
        self.stages = nn.Sequential(*stages)
        self.out_channels = w[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class SpatialSoftmax(nn.Module):
    """Keypoints as expected image coordinates in [-1, 1] of softmax-normalised feature maps."""

    def __init__(self, channels: int, keypoints: int = 32):
        super().__init__()
        self.proj = nn.Conv2d(channels, keypoints, 1)
        self.keypoints = keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        maps = self.proj(x).flatten(2)  # N x K x HW
        attn = torch.softmax(maps, dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        ex = (attn * gx.reshape(1, 1, -1)).sum(-1)
        ey = (attn * gy.reshape(1, 1, -1)).sum(-1)
        return torch.stack([ex, ey], dim=-1).reshape(n, 2 * self.keypoints)


class CameraEncoder(nn.Module):
    """uint8-range image batch N x 3 x H x W (already cropped, float in [0, 1]) -> N x feature_dim."""

    def __init__(self, width: int, keypoints: int, feature_dim: int, stride: int = 32):
        super().__init__()
        self.trunk = ResNet18Trunk(width, stride)
        self.pool = SpatialSoftmax(self.trunk.out_channels, keypoints)
        self.out = nn.Linear(2 * keypoints, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.pool(self.trunk(x * 2.0 - 1.0)))


class ImageEncoder(nn.Module):
    """One CameraEncoder per camera; frames are folded into the batch so weights are shared in time."""

    def __init__(self, cameras: list[str], width: int, keypoints: int, feature_dim: int, stride: int = 32):
        super().__init__()
        self.cameras = list(cameras)
        self.nets = nn.ModuleDict({c: CameraEncoder(width, keypoints, feature_dim, stride) for c in self.cameras})
        self.out_dim = feature_dim * len(self.cameras)

    def forward(self, images: dict[str, torch.Tensor]) -> torch.Tensor:
        """images[image_key(cam)]: N x h x w x 3 uint8 (or float 0..255), already cropped -> N x out_dim."""
        feats = []
        for cam in self.cameras:
            x = images[image_key(cam)]
            x = x.permute(0, 3, 1, 2).to(torch.float32) / 255.0
            feats.append(self.nets[cam](x))
        return torch.cat(feats, dim=-1)


def center_crop_offsets(h: int, w: int, ch: int, cw: int) -> tuple[int, int]:
    return (h - ch) // 2, (w - cw) // 2


def crop_tensor_center(x: torch.Tensor, ch: int, cw: int) -> torch.Tensor:
    """Center crop of a ... x H x W x 3 tensor."""
    h, w = x.shape[-3], x.shape[-2]
    if ch > h or cw > w:
        raise ValueError(f"crop {ch}x{cw} is larger than the images {h}x{w}")
    top, left = center_crop_offsets(h, w, ch, cw)
    return x[..., top : top + ch, left : left + cw, :]
