"""The seed 002 grid CNN: size, output grid, global attention, checkpoints."""

from __future__ import annotations

import pytest
import torch

from core.errors import UserError
from segmentation.model import (
    GridNet,
    GridNetConfig,
    count_parameters,
    fuse_for_inference,
    load_checkpoint,
    native_input_px,
    save_checkpoint,
)

SEED_PARAMS = 23_647_649  # seed 002, "Training"


def test_full_network_has_the_seed_parameter_count():
    n = count_parameters(GridNet())
    assert abs(n - SEED_PARAMS) / SEED_PARAMS < 0.03, n


def test_seed_input_gives_one_confidence_per_cell():
    config = GridNetConfig(width=0.125)
    assert config.input_px == (496, 304) and config.grid == (31, 19)
    with torch.inference_mode():
        y = GridNet(config).eval()(torch.rand(2, 1, 304, 496))
    assert y.shape == (2, 1, 19, 31)
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0


def test_width_multiplier_shrinks_the_network():
    small = count_parameters(GridNet(GridNetConfig(width=0.125)))
    assert 200_000 < small < 600_000  # ≈ 1/64 of the full size (channels² scaling)


def test_native_input_never_upsamples():
    assert native_input_px((341, 227)) == (336, 224)
    assert native_input_px((352, 240)) == (352, 240)
    with pytest.raises(ValueError):
        GridNetConfig(input_px=(341, 227))


def test_attention_gives_a_global_receptive_field():
    # 1024 px is beyond the receptive field of the convolutions alone; only the
    # transformer in C3TR lets the far end of the strip see a change at the near end.
    torch.manual_seed(0)
    model = GridNet(GridNetConfig(width=0.125)).eval()
    x = torch.rand(1, 1, 32, 1024)
    with torch.inference_mode():
        y0 = model(x)
        x[..., :, :64] = 0.0
        y1 = model(x)
    assert float((y1[..., -1] - y0[..., -1]).abs().max()) > 1e-6


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(1)
    model = GridNet(GridNetConfig(width=0.125, input_px=(336, 224))).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, {"epoch": 3})
    loaded, meta = load_checkpoint(path)
    assert meta["epoch"] == 3 and loaded.config == model.config
    x = torch.rand(1, 1, 224, 336)
    assert torch.allclose(loaded(x), model(x), atol=2e-3)  # weights stored in fp16


def test_bad_checkpoint_is_a_user_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="bad.pt"):
        load_checkpoint(bad)


def test_folding_batchnorm_keeps_the_outputs():
    torch.manual_seed(2)
    model = GridNet(GridNetConfig(width=0.125, input_px=(336, 224)))
    for m in model.modules():  # non-trivial statistics, else folding is a no-op
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    model.eval()
    x = torch.rand(2, 1, 224, 336)
    with torch.inference_mode():
        expected = model(x)
        fused = fuse_for_inference(model)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
        assert torch.allclose(fused(x), expected, atol=1e-5)
