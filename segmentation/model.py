"""The attention-enhanced grid CNN of seed 002 ("Network architecture", Figure 3).

Input: one gray patch, values in [0, 1], resized (bicubic) to a multiple of 16 —
496×304 for the seed's 341×227 patch. Layout, as the seed describes it:

- Input_Conv1: a CBA block (conv 7×7, 64 ch, stride 1, padding 3, no bias, BN, ReLU);
- four downsampling modules of ResNet-50 bottlenecks (base widths 64/128/256/512,
  expansion 4, repeats 3/4/6/3), each halving the resolution: 16× in all;
- Out_Conv6: a reducing 1×1 CBA, a C3TR block (YOLOv5's C3 with its bottlenecks
  replaced by a transformer whose positional encoding is learned by a linear layer
  and whose embedding by multi-head attention) and a 1×1 conv with a sigmoid:
  one crack confidence per grid cell.

The full network has 23.65 M parameters (seed: 23,647,649; see ``tests/test_seg_model.py``).
``width`` scales every channel count for CPU variants; ``input_px`` picks the input
size (the seed's 496×304, or the patch size itself for native resolution).
The network is fully convolutional apart from the attention, which is global, so
it accepts any input whose sides are multiples of 16.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from core.atomic import atomic_path
from core.errors import UserError

#: Total downsampling: four stride-2 stages after a stride-1 stem.
STRIDE = 16


@dataclass(frozen=True, kw_only=True)
class GridNetConfig:
    """Hyper-parameters that fix the architecture (saved beside the weights)."""

    width: float = 1.0
    """Channel multiplier; 1.0 is the seed's network, 0.125–0.25 are CPU variants."""
    input_px: tuple[int, int] = (496, 304)
    """Network input (w, h); the seed's bicubic upscaling of a 341×227 patch."""
    head_ch: int = 64
    """Channels after the reducing conv of the output module (at width 1)."""
    heads: int = 4
    """Attention heads in the transformer layer (YOLOv5's C3TR default)."""
    tr_layers: int = 1
    """Transformer layers inside C3TR."""

    def __post_init__(self) -> None:
        w, h = self.input_px
        if w % STRIDE or h % STRIDE or w <= 0 or h <= 0:
            raise ValueError(f"input_px {self.input_px} must be positive multiples of {STRIDE}")
        if self.width <= 0:
            raise ValueError(f"width {self.width} must be positive")

    @property
    def grid(self) -> tuple[int, int]:
        """Output grid (cols, rows) for one patch."""
        return self.input_px[0] // STRIDE, self.input_px[1] // STRIDE

    def channels(self, c: int) -> int:
        """Scale a width-1 channel count, kept a multiple of 8 (attention heads divide it)."""
        return max(8, int(round(c * self.width / 8)) * 8)


def native_input_px(patch_px: tuple[int, int]) -> tuple[int, int]:
    """Input size for native resolution: the patch rounded *down* to multiples of 16.

    A 341×227 patch becomes 336×224 (a 1.5 % shrink, never an upsampling), so the
    grid cells still tile the patch exactly and patches still tile the image.
    """
    w, h = patch_px
    if w < STRIDE or h < STRIDE:
        raise ValueError(f"patch {patch_px} is smaller than one grid cell ({STRIDE} px)")
    return w // STRIDE * STRIDE, h // STRIDE * STRIDE


class CBA(nn.Sequential):
    """Conv → BatchNorm → ReLU; no conv bias because BN follows (seed 002, Input_Conv1)."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, k, stride, padding=k // 2, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )


class Bottleneck(nn.Module):
    """ResNet-50 bottleneck (1×1 reduce, 3×3, 1×1 expand ×4), stride on the 3×3 (ResNet v1.5)."""

    expansion = 4

    def __init__(self, c_in: int, base: int, stride: int) -> None:
        super().__init__()
        c_out = base * self.expansion
        self.body = nn.Sequential(
            CBA(c_in, base, 1),
            CBA(base, base, 3, stride),
            nn.Conv2d(base, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        # The "downsampling block" of Figure 3(c): a projection shortcut when shape changes.
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.body(x)
        out += self.shortcut(x)  # in place: on CPU this network is memory-bound, a fresh tensor costs time
        return self.act(out)


class TransformerLayer(nn.Module):
    """One YOLOv5 transformer layer: q/k/v projections, multi-head attention, a linear MLP, residuals."""

    def __init__(self, c: int, heads: int) -> None:
        super().__init__()
        self.q = nn.Linear(c, c, bias=False)
        self.k = nn.Linear(c, c, bias=False)
        self.v = nn.Linear(c, c, bias=False)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)
        self.fc1 = nn.Linear(c, c, bias=False)
        self.fc2 = nn.Linear(c, c, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.attn(self.q(x), self.k(x), self.v(x), need_weights=False)[0] + x
        return self.fc2(self.fc1(x)) + x


class TransformerBlock(nn.Module):
    """Tokens = grid cells; the positional encoding is learned by a linear layer (seed 002, Fig. 3(e))."""

    def __init__(self, c: int, heads: int, layers: int) -> None:
        super().__init__()
        self.pos = nn.Linear(c, c)
        self.layers = nn.Sequential(*(TransformerLayer(c, heads) for _ in range(layers)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        tokens = x.flatten(2).transpose(1, 2)  # (b, h·w, c): every cell attends to every cell
        tokens = self.layers(tokens + self.pos(tokens))
        return tokens.transpose(1, 2).reshape(b, c, h, w)


class C3TR(nn.Module):
    """YOLOv5's C3 block with a transformer in its main branch: the global receptive field of seed 002."""

    def __init__(self, c: int, heads: int, layers: int) -> None:
        super().__init__()
        half = c // 2
        self.cv1 = CBA(c, half)
        self.cv2 = CBA(c, half)
        self.cv3 = CBA(2 * half, c)
        self.tr = TransformerBlock(half, heads, layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat((self.tr(self.cv1(x)), self.cv2(x)), dim=1))


class GridNet(nn.Module):
    """Grid crack classifier: (b, 1, H, W) gray in [0, 1] → (b, 1, H/16, W/16) crack confidence."""

    def __init__(self, config: GridNetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or GridNetConfig()
        ch = config.channels
        self.stem = CBA(1, ch(64), 7, 1)
        stages: list[nn.Module] = []
        c_in = ch(64)
        for base, repeats in ((64, 3), (128, 4), (256, 6), (512, 3)):
            blocks = []
            for i in range(repeats):
                blocks.append(Bottleneck(c_in, ch(base), stride=2 if i == 0 else 1))
                c_in = ch(base) * Bottleneck.expansion
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.Sequential(*stages)
        c_head = ch(config.head_ch)
        self.head = nn.Sequential(
            CBA(c_in, c_head),
            C3TR(c_head, config.heads, config.tr_layers),
            nn.Conv2d(c_head, 1, 1),
        )

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid scores; training uses these for numerically stable losses."""
        return self.head(self.stages(self.stem(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(x))


def fuse_for_inference(model: GridNet) -> GridNet:
    """Fold every BatchNorm into the convolution before it (eval statistics): same outputs, fewer passes.

    Every conv→BN pair in this network sits next to each other in one ``nn.Sequential``
    (CBA, the bottleneck body, the projection shortcut), so walking those suffices. The
    result is for inference only: it has no BN left to train or to save.
    """
    model.eval()
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            if isinstance(seq[i], nn.Conv2d) and isinstance(seq[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(seq[i], seq[i + 1])
                seq[i + 1] = nn.Identity()
    return model


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters (the figure the seed reports)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def save_checkpoint(path: Path, model: GridNet, extra: dict | None = None, half: bool = True) -> Path:
    """Save weights (fp16 by default: shipped files stay a few MB) with the config that rebuilds them."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    doc = {"config": asdict(model.config), "state_dict": state, **(extra or {})}
    with atomic_path(Path(path)) as tmp:
        torch.save(doc, tmp)
    return Path(path)


def load_checkpoint(path: Path) -> tuple[GridNet, dict]:
    """Rebuild a :class:`GridNet` from :func:`save_checkpoint` output; returns (model in eval mode, metadata)."""
    try:
        doc = torch.load(Path(path), map_location="cpu", weights_only=True)
        config = GridNetConfig(**{**doc["config"], "input_px": tuple(doc["config"]["input_px"])})
        model = GridNet(config)
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in doc["state_dict"].items()})
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, pickle.UnpicklingError) as e:
        raise UserError(f"{path}: not a GridNet checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from e
    model.eval()
    meta = {k: v for k, v in doc.items() if k not in ("config", "state_dict")}
    return model, meta
