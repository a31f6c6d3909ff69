"""The built-in segmentation network: a small RGB-D U-Net in plain ``torch.nn`` (no torchvision).

The network takes the frame at half the camera resolution (424×240 for an 848×480 D405 stream).
A stride-2 stem moves the encoder to a quarter of the camera resolution at once; the decoder
predicts there, and a light refinement stage at the network's input resolution (one 3×3 and one
1×1 convolution over the input channels and the upsampled coarse logits) sharpens the edges.
For inference :func:`fuse_for_inference` folds the batch norms into the convolutions and switches
to channels-last memory, which oneDNN runs several times faster for these few-channel layers.

Input channels (built by :func:`rog_cell.cell.perception.builtin_segmenter.make_input`): red,
green, blue (scaled to about ±1), depth relative to the scene median (metres / 0.05) and the
depth-valid fraction.

Output channels (:data:`OUTPUT_CHANNELS`), all logits:

* ``body`` — the pixel belongs to a produce body (its root region included);
* ``onion`` — given a body pixel, the produce is an onion (rather than a tomato);
* ``root`` — the pixel belongs to a root region;
* ``core`` — the instance-normalised distance to the silhouette: ``sigmoid(core)`` is 1 at the
  innermost pixel of each body and 0 at its edge; its seeds split touching bodies.

This module only defines the network; decoding into instances lives in the segmenter module.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "OUTPUT_CHANNELS",
    "IN_CHANNELS",
    "NetConfig",
    "RootSegNet",
    "count_parameters",
    "fuse_for_inference",
]

OUTPUT_CHANNELS: tuple[str, ...] = ("body", "onion", "root", "core")
"""Names of the output channels, in order."""
IN_CHANNELS = 5
"""RGB, relative depth, depth-valid fraction."""


@dataclass(frozen=True, slots=True)
class NetConfig:
    """Widths of the network.

    Attributes:
        widths: channels at 1/2, 1/4, 1/8 and 1/16 of the network's input resolution.
        refine: channels of the refinement stage at the input resolution.
    """

    widths: tuple[int, int, int, int] = (16, 24, 32, 48)
    refine: int = 8

    def __post_init__(self) -> None:
        if len(self.widths) != 4 or any(w < 1 for w in self.widths) or self.refine < 1:
            raise ValueError(f"NetConfig needs 4 positive widths and refine >= 1, got {self}")

    def to_json(self) -> dict[str, object]:
        return {"widths": list(self.widths), "refine": self.refine}

    @classmethod
    def from_json(cls, data: dict[str, object]) -> NetConfig:
        widths = data.get("widths")
        if not isinstance(widths, list | tuple):
            raise ValueError(f"NetConfig.widths must be a list, got {widths!r}")
        w1, w2, w3, w4 = (int(w) for w in widths)
        return cls(widths=(w1, w2, w3, w4), refine=int(data.get("refine", 8)))  # type: ignore[arg-type]


def _conv_bn(c_in: int, c_out: int, *, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def _resize(x: torch.Tensor, size: torch.Size | tuple[int, int]) -> torch.Tensor:
    """Bilinear resize (``align_corners=False``) to ``size`` (h, w).

    bfloat16 tensors are resized in float32 and converted back (channels-last): PyTorch's CPU
    bilinear kernel is 2–3× slower in bfloat16, and worst for few channels in channels-last
    memory (the 4-channel output: 2 ms instead of 0.3 ms). float32 tensors take the plain path,
    so training is unaffected.
    """
    if x.dtype != torch.bfloat16:
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    src = x.float() if x.shape[1] > 8 else x.float().contiguous()  # few channels: NCHW is faster
    y = F.interpolate(src, size=size, mode="bilinear", align_corners=False)
    return y.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)


class _Up(nn.Module):
    """Bilinear upsampling to the skip's size, concatenation, one 3×3 convolution."""

    def __init__(self, c_low: int, c_skip: int, c_out: int) -> None:
        super().__init__()
        self.conv = _conv_bn(c_low + c_skip, c_out)

    def forward(self, low: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = _resize(low, skip.shape[-2:])
        return self.conv(torch.cat([up, skip], dim=1))


class RootSegNet(nn.Module):
    """Small RGB-D U-Net with a stride-2 stem and an input-resolution refinement stage.

    ``forward`` maps ``(B, 5, H, W)`` float32 to ``(B, 4, H, W)`` logits (channels as in
    :data:`OUTPUT_CHANNELS`); H and W may be any size ≥ 16.
    """

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config or NetConfig()
        w1, w2, w3, w4 = self.config.widths
        n_out = len(OUTPUT_CHANNELS)
        self.stem = _conv_bn(IN_CHANNELS, w1, stride=2)
        self.down2 = nn.Sequential(_conv_bn(w1, w2, stride=2), _conv_bn(w2, w2))
        self.down3 = nn.Sequential(_conv_bn(w2, w3, stride=2), _conv_bn(w3, w3))
        self.down4 = nn.Sequential(_conv_bn(w3, w4, stride=2), _conv_bn(w4, w4))
        self.up3 = _Up(w4, w3, w3)
        self.up2 = _Up(w3, w2, w2)
        self.up1 = _Up(w2, w1, w1)
        self.coarse = nn.Conv2d(w1, n_out, 1)
        self.refine = nn.Sequential(
            nn.Conv2d(IN_CHANNELS + n_out, self.config.refine, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(self.config.refine, n_out, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1 = self.stem(x)
        x2 = self.down2(x1)
        x3 = self.down3(x2)
        x4 = self.down4(x3)
        y = self.up1(self.up2(self.up3(x4, x3), x2), x1)
        coarse = _resize(self.coarse(y), x.shape[-2:])
        return coarse + self.refine(torch.cat([x, coarse], dim=1))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


@torch.no_grad()
def fuse_for_inference(model: RootSegNet) -> RootSegNet:
    """An eval-mode copy with every BatchNorm folded into its convolution, in channels-last memory.

    The copy computes the same function as ``model.eval()`` (to float rounding); feed it
    channels-last inputs (``x.contiguous(memory_format=torch.channels_last)``) for speed.
    """
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if not (isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)):
                continue
            assert bn.running_var is not None and bn.running_mean is not None
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
            conv.weight.copy_(conv.weight * scale[:, None, None, None])
            conv.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)
            module[i + 1] = nn.Identity()
    return fused.to(memory_format=torch.channels_last)
