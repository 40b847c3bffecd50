"""Consistency alignment module (CAM): 3D point features splatted into the 12 views must match
the 2D branch's visual features up-sampled to the image resolution.

Decisions (documented in the model's README section / report):
- Both sides end in a BatchNorm without affine parameters, so neither projection can shrink its
  output to a constant to make the MSE vanish (the loss is only meaningful at unit variance).
- The MSE counts covered pixels only (rendered coverage alpha > 0.5): the background of a splat
  is 0 by construction while the 2D features there are arbitrary, and matching background would
  teach the 3D side nothing. The splat is divided by its coverage (a visibility-weighted mean of
  the pixel's point features), so semi-transparent pixels are not pulled towards 0.
- Both the 3D projection and the 2D up-sampler are trained in stage 2 (the only stage in which
  the 3D branch runs); both are submodules of GEAL and therefore in every checkpoint.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geal.models.linear import linear
from geal.models.losses import consistency_loss

COVERAGE_THRESHOLD = 0.5


class PointProjection(nn.Module):
    """Conv1d 512 -> 256 -> 64 over per-point features, ending in a non-affine BatchNorm."""

    def __init__(self, in_dim: int = 512, dims: Sequence[int] = (256, 64)):
        super().__init__()
        hidden, out = dims
        self.net = nn.Sequential(
            nn.Conv1d(in_dim, hidden, 1, bias=False), nn.BatchNorm1d(hidden), nn.ReLU(inplace=True),
            nn.Conv1d(hidden, out, 1, bias=False), nn.BatchNorm1d(out, affine=False),
        )

    def forward(self, features: Tensor) -> Tensor:
        """features [B, N, in_dim] -> [B, N, out]."""
        # The 1x1 convolutions as matmuls on channel-last rows (the same weights and BatchNorm
        # statistics, over B*N rows): no [B, C, N] transposed copies forward or backward.
        conv1, norm1, relu, conv2, norm2 = self.net
        rows = features.reshape(-1, features.shape[-1])
        rows = norm2(linear(relu(norm1(linear(rows, conv1.weight[:, :, 0]))), conv2.weight[:, :, 0]))
        return rows.reshape(*features.shape[:-1], rows.shape[-1])


class ImageUpsampler(nn.Module):
    """Three x2 up-sampling stages (ConvTranspose2d k=2 s=2 + BN + ReLU; the last ends in a
    non-affine BN), then a bilinear resize to image_size if the grid was not image_size/8."""

    def __init__(self, in_dim: int = 512, channels: Sequence[int] = (128, 64, 64), image_size: int = 112):
        super().__init__()
        layers: list[nn.Module] = []
        for i, ch in enumerate(channels):
            last = i == len(channels) - 1
            layers += [nn.ConvTranspose2d(in_dim, ch, 2, stride=2, bias=False),
                       nn.BatchNorm2d(ch, affine=not last)]
            if not last:
                layers.append(nn.ReLU(inplace=True))
            in_dim = ch
        self.net = nn.Sequential(*layers)
        self.image_size = image_size

    def forward(self, grid: Tensor) -> Tensor:
        """grid [M, in_dim, h, w] -> [M, C_cam, image_size, image_size]."""
        out = self.net(grid)
        if out.shape[-1] != self.image_size or out.shape[-2] != self.image_size:
            out = F.interpolate(out, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        return out


class CAM(nn.Module):
    """The two projections and the covered-pixel MSE between them."""

    def __init__(self, point_dim: int = 512, image_dim: int = 512, dims: Sequence[int] = (256, 64),
                 up_channels: Sequence[int] = (128, 64, 64), image_size: int = 112):
        super().__init__()
        self.point_projection = PointProjection(point_dim, dims)
        self.upsampler = ImageUpsampler(image_dim, up_channels, image_size)

    def forward(self, points: Tensor, point_features: Tensor, image_grid: Tensor) -> Tensor:
        """
        Args:
            points: Tensor  # [B, N, 3] (any scale; geal.render normalises)
            point_features: Tensor  # [B, N, point_dim], 3D branch
            image_grid: Tensor  # [B*V, image_dim, h, w], 2D branch features of the V views

        Returns:
            scalar MSE over covered pixels and all channels.
        """
        from geal.render import render_point_values

        B, N, _ = points.shape
        projected = self.point_projection(point_features)  # [B, N, C]
        ones = projected.new_ones(B, N, 1)
        # Channels last, as the rasterizer writes them (a view): [B, V, H, W, C+1]
        rendered = render_point_values(points, torch.cat([projected, ones], dim=-1)).permute(0, 1, 3, 4, 2)
        coverage = rendered[..., -1]
        covered = coverage > COVERAGE_THRESHOLD  # [B, V, H, W]
        target = self.upsampler(image_grid)
        target = target.reshape(B, -1, *target.shape[1:]).permute(0, 1, 3, 4, 2)  # [B, V, H, W, C]
        if target.shape != rendered[..., :-1].shape:
            shape = tuple(target.permute(0, 1, 4, 2, 3).shape)
            raise ValueError(f"CAM: 2D features {shape} do not match the splatted 3D features "
                             f"{tuple(rendered[..., :-1].permute(0, 1, 4, 2, 3).shape)}")
        # Only covered pixels count, so only they are gathered ([P, C]) before any arithmetic.
        # Alpha-normalised splat: the visibility-weighted mean feature of the pixel's points, on the
        # same scale as the 2D features however opaque the pixel is.
        # One gather of features and coverage together: each gather's backward scatters into a
        # zeroed tensor of the whole render (3 x 12 x 112 x 112 x 17 floats in the quickstart).
        picked = rendered[covered]  # [P, C + 1]
        splat = picked[:, :-1] / picked[:, -1:].clamp_min(COVERAGE_THRESHOLD)
        return consistency_loss(splat, target[covered])  # 0 when no pixel is covered
