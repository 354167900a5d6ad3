"""Weight-only int8 weights of the per-frame path (empose_core.streaming.int8, weights='int8')."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.errors import InputError
from empose_core.models import ModelConfig, build_estimator
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.streaming import StreamingEstimator
from empose_core.streaming.int8 import INT8_MIN_ELEMENTS, Int8Matrix, addmm, check_weight_format, maybe_int8

sys.path.insert(0, str(Path(__file__).parent))
from test_streaming import RATE, assert_outputs_close, frames_of, recording, stacked, stream  # noqa: E402

INT8_ATOL = 5e-4
pytestmark = pytest.mark.skipif(not hasattr(torch, "_weight_int8pack_mm"), reason="torch without the int8 kernel")


@pytest.mark.parametrize("k", [152, 308, 512, 668])  # 152 and 308 are not multiples of 32: padded
def test_int8_matrix_is_the_rounded_weight(k):
    g = torch.Generator().manual_seed(k)
    w = 0.05 * torch.randn(k, 300, generator=g)
    q = Int8Matrix(w)
    deq = q.dequantized()
    # per output column: symmetric rounding to the stored scale, never clipped (scale >= max |w| / 127)
    scale = q.scale.float()
    assert bool((scale * 127 >= w.abs().amax(0)).all()) and bool((scale * 127 <= w.abs().amax(0) * 1.01).all())
    assert bool(((deq - w).abs() <= 0.5 * scale[None] * (1 + 1e-5)).all())
    a = torch.randn(5, k, generator=g)
    got = q.mm(a)
    assert got.shape == (5, 300) and got.dtype == torch.float32
    # the kernel multiplies bf16 inputs with the stored weight: close to that product ...
    ref = a.bfloat16().float() @ deq
    assert float((got - ref).norm() / ref.norm()) < 1e-2
    # ... and about 1 % from the float32 product
    err = float((got - a @ w).norm() / (a @ w).norm())
    assert 1e-4 < err < 3e-2
    bias = torch.randn(300, generator=g)
    torch.testing.assert_close(addmm(bias, a, q), got + bias)
    assert q.nbytes < w.numel() * 4 / 3


def test_small_matrices_stay_float_and_bad_settings_are_rejected():
    small = torch.randn(10, 20)
    assert maybe_int8(small, "int8") is small and maybe_int8(torch.randn(512, 512), "float32").dtype == torch.float32
    assert isinstance(maybe_int8(torch.randn(INT8_MIN_ELEMENTS // 64, 64), "int8"), Int8Matrix)
    assert check_weight_format("int8") == "int8"
    with pytest.raises(InputError, match="weights must be one of"):
        check_weight_format("int4")
    with pytest.raises(InputError, match="CPU only"):
        check_weight_format("int8", device="cuda")
    with pytest.raises(InputError, match="float32"):
        check_weight_format("int8", dtype=torch.float64)
    with pytest.raises(InputError, match="weights must be one of"):
        StreamingEstimator(_mid_estimator(), weights="fp16")


def _mid_estimator(kind: str = "lgd_rnn", seed: int = 0):
    """An untrained LGD RNN just big enough that its LSTM and MLP matrices become int8."""
    torch.manual_seed(seed)
    cfg = ModelConfig(kind=kind, sensors="12", rnn_hidden=128, hidden=256, num_blocks=1, num_iterations=2)
    return build_estimator(cfg).eval()


def _count_int8(lean) -> int:
    mats = list(lean.lstm.w_cat) + [lean.iter_mlps.w0_var, lean.iter_mlps.w0_const]
    mats += [w for layer in lean.iter_mlps.hidden_layers for w in (layer[0] if lean.iter_mlps.int8_hidden else ())]
    return sum(isinstance(m, Int8Matrix) for m in mats)


def test_int8_stream_is_close_to_float32_and_equals_its_own_offline_run():
    est = _mid_estimator()
    meas = recording(50, seed=4)
    mask = meas.mask.clone()
    rng = np.random.default_rng(1)
    mask[torch.as_tensor(rng.random(mask.shape) < 0.1)] = False
    meas = SensorMeasurements(meas.positions, meas.rotations, mask, meas.names)
    kw = dict(shape_warmup_s=0.1, transition_frames=2)
    q = StreamingEstimator(est, weights="int8", **kw)
    assert q.weights == "int8" and _count_int8(q.lean) >= 5
    f32 = stream(StreamingEstimator(est, **kw), frames_of(meas))
    i8 = stream(q, frames_of(meas))
    assert [o.valid for o in i8] == [o.valid for o in f32]
    d = (stacked(i8, "joints") - stacked(f32, "joints")).norm(dim=-1)
    assert bool(torch.isfinite(d).all()) and 0 < float(d.max()) < 0.05  # different, but by millimetres
    res = StreamingEstimator(est, weights="int8", **kw).run_offline(meas, np.arange(50) / RATE, chunk=16)
    # batched rows round their bf16 layer inputs a little differently from one row (a float32 ulp can
    # flip a bf16 rounding), so the tolerance is that of bf16, far below the int8-vs-float32 difference
    assert_outputs_close(i8, res, atol=INT8_ATOL)


def test_int8_two_stage_stream_equals_its_offline_run_and_baselines_refuse():
    sys.path.insert(0, str(Path(__file__).parent))
    torch.manual_seed(0)
    cfg = ModelConfig(kind="two_stage", sensors="12", stages={
        "mapper": {"kind": "joint_mapper", "sensors": "12", "hidden": 128, "num_layers": 2, "causal": True},
        "ik": {"kind": "lgd_ik", "sensors": "12", "hidden": 256, "num_blocks": 1, "num_iterations": 2,
               "analytic_init": True}})
    est = build_estimator(cfg).eval()
    meas = recording(30, seed=6)
    se = StreamingEstimator(est, weights="int8", shape_warmup_s=0.1)
    assert any(isinstance(w, Int8Matrix) for w in se.lean.lstm.w_cat)
    outs = stream(se, frames_of(meas))
    res = StreamingEstimator(est, weights="int8", shape_warmup_s=0.1).run_offline(meas, np.arange(30) / RATE)
    assert_outputs_close(outs, res, atol=INT8_ATOL)
    birnn = build_estimator(ModelConfig(kind="birnn", sensors="12", causal=True, hidden=16)).eval()
    with pytest.raises(InputError, match="implemented for LGD models"):
        StreamingEstimator(birnn, weights="int8")
