"""The lean per-frame path of the streaming estimator: the pure deploy-normalisation step, the fused
layers, the rotation helpers, the single-frame input checks, and what ``compile=True`` traces.

Speed itself is measured by ``empose bench models`` (docs/benchmarks.md), never asserted here.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.rotations import axis_angle_to_matrix, matrix_to_quaternion, skew
from empose_core.sensors.normalisation import DeployNormaliser, deploy_normalise
from empose_core.sensors.sets import SENSOR_NAMES, SENSOR_SET_6, SENSOR_TAGS
from empose_core.streaming import StreamingEstimator, TrackerInput
from empose_core.streaming.estimator import _ROOT, MIN_HORIZONTAL, _deploy_step, _HeldReference
from empose_core.streaming.fast import (FusedMLPPair, LeanLSTM, _iteration_const_dim, _mix, _rodrigues, _small_mm,
                                        _vee_antisymmetric, skew_basis)

sys.path.insert(0, str(Path(__file__).parent))
from test_streaming import RATE, frames_of, recording, stream, tiny_estimator  # noqa: E402


def random_rotations(n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return axis_angle_to_matrix(2.0 * torch.rand(n, 3, generator=g, dtype=dtype) - 1.0)


# ------------------------------------------------------------------------------------------------
# the pure deploy step


def test_deploy_step_follows_the_deploy_normaliser_and_the_batched_normalisation():
    t, g = 40, torch.Generator().manual_seed(0)
    pos = torch.randn(t, 12, 3, generator=g, dtype=torch.float64)
    rot = random_rotations(t * 12, 1).view(t, 12, 3, 3)
    mask = torch.rand(t, 12, generator=g) > 0.2
    mask[:3, _ROOT] = False  # no reference yet
    mask[3, _ROOT] = True
    mask[10:15, _ROOT] = False  # the back sensor missing: origin and heading held
    rot[20, _ROOT] = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    rot[21, _ROOT, :, 2] = torch.tensor([1e-4, 1.0, 0.0], dtype=torch.float64)  # normal ~vertical: heading held
    pos = torch.where(mask[..., None], pos, torch.zeros(()))  # the step's inputs are zero-filled
    rot = torch.where(mask[..., None, None], rot, torch.zeros(()))
    ref = _HeldReference(torch.float64, torch.device("cpu"))
    lib = DeployNormaliser(_ROOT, MIN_HORIZONTAL)
    outs = []
    for i in range(t):
        pn, rn, mn, o, h, ref.origin, ref.heading, ref.have = _deploy_step(pos[i], rot[i], mask[i], ref.origin,
                                                                           ref.heading, ref.have)
        want = lib(pos[i], rot[i], mask[i])
        for got, exp in zip((pn, rn, mn, o, h, ref.have), want):
            torch.testing.assert_close(got, exp, atol=1e-12, rtol=0)
        outs.append((pn, mn))
    bp, _, bm, frame = deploy_normalise(pos[None], rot[None], mask[None], _ROOT, MIN_HORIZONTAL)
    torch.testing.assert_close(torch.stack([o[0] for o in outs]), bp[0], atol=1e-12, rtol=0)
    assert torch.equal(torch.stack([o[1] for o in outs]), bm[0])
    assert not bool(frame.valid[0, :3].any()) and bool(frame.valid[0, 3:].all())


# ------------------------------------------------------------------------------------------------
# fused layers


def test_fused_mlp_pair_constant_part_equals_the_modules():
    est = tiny_estimator("6", dtype=torch.float64)
    net = est.net
    with torch.no_grad():  # BatchNorm statistics that are not the identity
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    d = _iteration_const_dim(net.pose_iter, net.shape_iter, bool(net.cfg.use_gradient))
    pair = FusedMLPPair(net.pose_iter, net.shape_iter, torch.float64, "cpu", const_dim=d)
    g = torch.Generator().manual_seed(2)
    z = torch.randn(5, net.pose_iter.net[0].in_features, generator=g, dtype=torch.float64)
    assert d == z.shape[1] - 2 * (66 + 10)  # features, then theta, beta and their gradients
    with torch.no_grad():
        a, b = net.pose_iter(z), net.shape_iter(z)
        for got in (pair(z), pair.iterate(pair.constant(z[:, :d]), z[:, d:])):
            torch.testing.assert_close(got[0], a, atol=1e-10, rtol=0)
            torch.testing.assert_close(got[1], b, atol=1e-10, rtol=0)
        # the held-shape step: the first MLP alone, from its own constant part
        torch.testing.assert_close(pair.iterate_a(pair.constant_a(z[:, :d]), z[:, d:]), a, atol=1e-10, rtol=0)


def test_lean_lstm_step_equals_nn_lstm():
    est = tiny_estimator("12", dtype=torch.float64)
    lstm = est.net.rnn
    lean = LeanLSTM(lstm, torch.float64, "cpu")
    x = torch.randn(1, 7, lstm.input_size, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    with torch.no_grad():
        want, (hw, cw) = lstm(x)
        state, hs = None, []
        for t in range(7):
            h, state = lean.step(x[:, t], state)
            hs.append(h)
    torch.testing.assert_close(torch.stack(hs, 1), want, atol=1e-12, rtol=0)
    torch.testing.assert_close(state[0], hw, atol=1e-12, rtol=0)
    torch.testing.assert_close(state[1], cw, atol=1e-12, rtol=0)


# ------------------------------------------------------------------------------------------------
# rotation and product helpers


def test_rotation_and_product_helpers():
    g = torch.Generator().manual_seed(4)
    aa = torch.cat([3.0 * torch.randn(50, 3, generator=g, dtype=torch.float64),
                    1e-5 * torch.randn(5, 3, generator=g, dtype=torch.float64),  # Taylor branch
                    torch.zeros(1, 3, dtype=torch.float64)])
    basis, eye = skew_basis(torch.float64, "cpu"), torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(_rodrigues(aa, basis, eye), axis_angle_to_matrix(aa), atol=1e-12, rtol=0)
    torch.testing.assert_close((aa[:, None, None, :] * basis).sum(-1), skew(aa), atol=0, rtol=0)
    m = torch.randn(4, 22, 3, 3, generator=g, dtype=torch.float64)
    want = torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    assert torch.equal(_vee_antisymmetric(m), want)
    k = torch.randn(22, 22, generator=g, dtype=torch.float64)
    for rows in (1, 400):  # the broadcast (few rows) and the matmul path
        x = torch.randn(rows, 22, 6, generator=g, dtype=torch.float64)
        torch.testing.assert_close(_mix(x, k), torch.einsum("bkc,kj->bjc", x, k), atol=1e-12, rtol=0)
    a, w, b = (torch.randn(*s, generator=g, dtype=torch.float64) for s in ((1, 10), (10, 30), (30,)))
    torch.testing.assert_close(_small_mm(a, w, b), b + a @ w, atol=1e-12, rtol=0)
    torch.testing.assert_close(_small_mm(a, w), a @ w, atol=1e-12, rtol=0)


# ------------------------------------------------------------------------------------------------
# single-frame input checks = the batched ones of run_offline


def _batched(se: StreamingEstimator, f: TrackerInput):
    pos, rot = se._as_tensor(f.positions), se._as_tensor(f.rotations)
    mask = torch.ones(pos.shape[0], dtype=torch.bool) if f.mask is None else torch.as_tensor(f.mask).bool()
    idx, reason = se._mapping(f.names, pos.shape[0])
    assert reason is None
    mats, nonfinite, badrot = se._check_readings(pos[None], rot[None], mask[None])
    arrays, reasons, dropped = se._to12(pos[None], mats, mask[None], nonfinite, badrot, idx)
    _, back_ok, act = se._flags(arrays)
    return arrays, reasons[0], int(dropped[0]), (bool(back_ok[0]), tuple(act[0].tolist()))


@pytest.mark.parametrize("bad_reading", ["frame", "sensor"])
def test_single_frame_preparation_matches_the_batched_checks(bad_reading):
    est = tiny_estimator("6")
    meas = recording(8, seed=2)
    quats = matrix_to_quaternion(meas.rotations)
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(1))
    idx6 = torch.tensor(SENSOR_SET_6.indices)
    frames = []
    for i in range(8):
        pos, rot, q = meas.positions[i].clone(), meas.rotations[i].clone(), quats[i].clone()
        mask = torch.ones(12, dtype=torch.bool)
        if i == 1:
            pos[3, 1] = float("nan")
        if i == 2:
            rot[4] *= 1.1  # not orthonormal
        if i == 3:
            rot[5] = -rot[5]  # a reflection (det -1)
        if i == 4:
            q[2] *= 1.5  # not a unit quaternion
            q[6, 0] = float("inf")
            mask[6] = False  # ... but masked out
        if i == 5:
            mask[_ROOT] = False
        if i == 6:
            rot[_ROOT] = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # heading undefined
        names = list(meas.names)
        frames.append(TrackerInput(i / RATE, pos, rot, mask, names))
        frames.append(TrackerInput(i / RATE, pos[perm], rot[perm], mask[perm], [SENSOR_TAGS[j] for j in perm]))
        frames.append(TrackerInput(i / RATE, pos, q, mask.numpy(), names))
        frames.append(TrackerInput(i / RATE, pos[idx6].numpy(), rot[idx6].double().numpy(), None,
                                   list(SENSOR_SET_6.names)))
    se = StreamingEstimator(est, bad_reading=bad_reading)
    reasons = set()
    for f in frames:
        _, arrays, reason, dropped, flags = se._prepare(f)
        want_arrays, want_reason, want_dropped, want_flags = _batched(se, f)
        for got, exp in zip(arrays, want_arrays):
            assert torch.equal(got, exp[0])
        assert (reason, dropped, flags) == (want_reason, want_dropped, want_flags)
        reasons.add(reason)
    if bad_reading == "frame":
        assert {None, "non_finite: NaN/inf in a reading marked valid",
                "bad_rotation: non-unit quaternion or non-orthonormal rotation marked valid"} == reasons
    else:
        assert reasons == {None}


# ------------------------------------------------------------------------------------------------
# what compile=True traces


class _GraphCounter:
    """A torch.compile backend that runs the traced graph eagerly and counts the graphs."""

    def __init__(self):
        self.graphs = 0

    def __call__(self, gm, example_inputs):
        self.graphs += 1
        return gm.forward


@pytest.mark.parametrize("kind,shape_update", [("lgd_rnn", "freeze"), ("lgd_rnn", "ema"), ("two_stage", "freeze")])
def test_one_graph_serves_the_whole_stream(kind, shape_update):
    """The stream runs exactly two traced per-frame graphs, one per shape phase (warm-up: free shape;
    then held shape, where the LGD steps skip the shape MLP): dropouts, a missing back sensor and a gap
    reset back into the warm-up add none (a recompilation in a live stream would stall it for
    minutes), and the traced graphs give the eager results."""
    from test_two_stage import tiny_two_stage

    est = tiny_estimator("6") if kind == "lgd_rnn" else tiny_two_stage()
    meas = recording(40, seed=9)
    mask = meas.mask.clone()
    mask[8:12, 2] = False
    mask[14:17, 0] = False
    stamps = np.arange(40) / RATE
    stamps[25:] += 1.0  # a gap: reset
    kw = dict(shape_warmup_s=0.1, shape_update=shape_update, shape_ema_tau_s=0.2)
    eager = stream(StreamingEstimator(est, **kw), frames_of(meas, stamps, mask))
    torch._dynamo.reset()
    counter = _GraphCounter()
    se = StreamingEstimator(est, **kw)
    se._core = torch.compile(se._frame, backend=counter, dynamic=False, fullgraph=True)
    try:
        traced = stream(se, frames_of(meas, stamps, mask))
    finally:
        torch._dynamo.reset()
    assert counter.graphs == 2
    assert se.stats.gap_resets == 1 and se.stats.shape_frozen > 0
    for a, b in zip(traced, eager):
        assert a.valid == b.valid and a.reason == b.reason and a.path == b.path
        torch.testing.assert_close(a.joints, b.joints, atol=1e-6, rtol=0)
        assert math.isclose(a.confidence, b.confidence, abs_tol=1e-6)


# ------------------------------------------------------------------------------------------------
# the benchmark's CPU-time columns


def test_bench_stream_reports_the_thread_cpu_time():
    from empose_core.bench.models import bench_stream, synthetic_recording

    est = tiny_estimator("12")
    meas, stamps = synthetic_recording(est.body_model, 30)
    out = bench_stream(est, meas, stamps, frames=12, threads=1, warmup=3)
    assert 0 < out["cpu_p50_ms"] <= out["cpu_p99_ms"]
    assert out["p50_ms"] <= out["p99_ms"] <= out["max_ms"] and out["invalid_frames"] == 0
    # after a reset, the 2 s shape warm-up at 120 Hz is timed apart from the 12 held-shape frames
    assert out["frames"] == 12 and out["warmup_frames"] == 240
    assert 0 < out["warmup_p50_ms"] <= out["warmup_p99_ms"] <= out["warmup_max_ms"]
    assert set(SENSOR_NAMES) >= set(meas.names)
