"""The two-stage denoiser (empose_core.models.two_stage, empose_core.streaming.two_stage)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.errors import EmposeError, InputError
from empose_core.models import ModelConfig, build_estimator, estimator_loss, load_checkpoint, save_checkpoint
from empose_core.models.lgd import reconstruction_loss
from empose_core.models.losses import LossConfig
from empose_core.models.two_stage import JointRenderer, combine_two_stage, joint_inputs_features, perturb_joints
from empose_core.rotations import axis_angle_to_matrix, geodesic_angle
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.normalisation import deploy_normalise
from empose_core.sensors.offsets import random_subject_offsets
from empose_core.streaming import LeanRenderer, StreamingEstimator
from empose_core.streaming.two_stage import TwoStageFallback, joint_loss_render

sys.path.insert(0, str(Path(__file__).parent))
from test_streaming import (RATE, assert_outputs_close, frames_of, library_per_frame, recording, stacked,  # noqa: E402
                            stream, tiny_estimator)

MAPPER = {"kind": "joint_mapper", "sensors": "12", "hidden": 16, "num_layers": 2, "causal": True}
IK = {"kind": "lgd_ik", "sensors": "12", "hidden": 16, "num_blocks": 1, "num_iterations": 2}


def tiny_two_stage(seed: int = 0, dtype=torch.float32, sensors: str = "12", analytic_init: bool = False):
    torch.manual_seed(seed)
    cfg = ModelConfig(kind="two_stage", sensors=sensors,
                      stages={"mapper": dict(MAPPER, sensors=sensors),
                              "ik": dict(IK, sensors=sensors, analytic_init=analytic_init)})
    est = build_estimator(cfg, dtype=dtype).eval()
    with torch.no_grad():  # untrained BatchNorm statistics that are not the identity
        for m in est.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 2.0)
        if analytic_init:  # the correction starts at zero; make it non-zero so that both terms are tested
            est.net.ik.pose_init.net[-1].weight.normal_(0.0, 0.05)
    return est


# ------------------------------------------------------------------------------------------------
# model, losses, checkpoints


def test_joint_loss_gradient_matches_autograd():
    est = tiny_two_stage(dtype=torch.float64)
    r = LeanRenderer(est)
    g = torch.Generator().manual_seed(0)
    theta = 0.4 * torch.randn(5, 66, generator=g, dtype=torch.float64)
    theta[0, 3:6] = 0.0  # a zero joint rotation: the small-angle branch of the Jacobian
    beta = torch.randn(5, 10, generator=g, dtype=torch.float64)
    tj = 0.3 * torch.randn(5, 22, 3, generator=g, dtype=torch.float64)
    tr = axis_angle_to_matrix(torch.randn(5, 22, 3, generator=g, dtype=torch.float64))
    lean = joint_loss_render(r, theta, beta, tj, tr, grad=True)
    th, be = theta.clone().requires_grad_(), beta.clone().requires_grad_()
    j, rot, _ = JointRenderer(est.body_model)(th, be)
    torch.testing.assert_close(lean.joints, j.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(lean.rotations, rot.detach(), atol=1e-12, rtol=0)
    loss = reconstruction_loss(tj, tr, j, rot, torch.ones(5, 22, dtype=torch.bool)).sum()
    gt, gb = torch.autograd.grad(loss, [th, be])
    torch.testing.assert_close(lean.grad_theta, gt, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(lean.grad_beta, gb, atol=1e-10, rtol=1e-8)


def _windows(cfg_over: dict | None = None, batch: int = 2, window: int = 8):
    from empose_core.data.windows import DataConfig, WindowSynthesizer

    cfg = DataConfig(window=window, batch_size=batch, pool_clips=2, clip_seconds=8.0, offset_subjects=2,
                     num_workers=0, noise="joint_mapper", **(cfg_over or {}))
    return WindowSynthesizer(cfg, seed=3).batch()


def test_windows_carry_joint_orientations_and_noisy_ik_inputs():
    b = _windows({"ik_inputs": True, "ik_noise_m": 0.02, "ik_noise_rad": 0.1})
    r = b["joint_rotations"]
    assert r.shape == (2, 8, 22, 3, 3)
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3).expand_as(r), atol=1e-5, rtol=0)
    d = (b["ik_joints"] - b["joints"]).std()
    assert 0.012 < float(d) < 0.03
    ang = geodesic_angle(b["ik_rotations"], r)
    assert 0.05 < float(ang.mean()) < 0.3
    plain = _windows()
    assert "ik_joints" not in plain


def test_stage_losses_fall_with_training_steps():
    from empose_core.models import LossConfig

    torch.manual_seed(0)
    batch = _windows({"ik_inputs": True}, batch=4, window=8)
    for stage in (MAPPER, IK):
        est = build_estimator(ModelConfig(**stage)).train()
        opt = torch.optim.Adam(est.net.parameters(), lr=3e-3)
        losses = []
        for _ in range(6):
            opt.zero_grad()
            loss = estimator_loss(est, est(batch), batch, LossConfig(fk_weight=1.0, pose_weight=0.1))["total"]
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        assert losses[-1] < losses[0], (stage["kind"], losses)


def test_analytic_pose_reproduces_the_joint_orientations_and_starts_the_ik():
    from empose_core.models.lgd import analytic_pose

    est = tiny_two_stage(dtype=torch.float64, analytic_init=True)
    bm = est.body_model
    torch.manual_seed(2)
    theta = 0.7 * torch.randn(6, 66, dtype=torch.float64)
    beta = torch.randn(6, 10, dtype=torch.float64)
    gt = bm.forward_joints(theta.reshape(6, 22, 3), beta)
    rec = bm.forward_joints(analytic_pose(gt.joint_rotations[:, :22]).reshape(6, 22, 3), beta)
    torch.testing.assert_close(rec.joint_rotations[:, :22], gt.joint_rotations[:, :22])
    torch.testing.assert_close(rec.joints[:, :22], gt.joints[:, :22])
    # with the correction zeroed, the IK's initial estimate is the analytic pose of its input orientations
    ik = est.net.ik
    torch.nn.init.zeros_(ik.pose_init.net[-1].weight)
    j, r = gt.joints[:, :22][None], gt.joint_rotations[:, :22][None]
    with torch.no_grad():
        out = ik(joint_inputs_features(j, r), j, r, torch.ones(1, 6, 22, dtype=torch.bool), JointRenderer(bm))
    theta0 = out["history"][0][0].reshape(6, 22, 3)
    torch.testing.assert_close(bm.forward_joints(theta0, beta).joint_rotations[:, :22], gt.joint_rotations[:, :22])
    with pytest.raises(InputError, match="lgd_ik"):
        ModelConfig(kind="lgd_rnn", sensors="12", analytic_init=True)


def test_bone_basis_is_exact_and_least_squares_recovers_the_shape():
    from empose_core.models.lgd import shape_from_joints

    est = tiny_two_stage(dtype=torch.float64, analytic_init=True)
    render = JointRenderer(est.body_model)
    torch.manual_seed(3)
    theta = 0.5 * torch.randn(2, 8, 66, dtype=torch.float64)
    beta = torch.randn(2, 10, dtype=torch.float64)
    joints = render(theta.reshape(16, 66), beta.repeat_interleave(8, 0))[0]
    # the bones, turned into their parents' rest frames, are the rest bones of beta: exact
    bx0, bdirs, btarget = render.bone_basis(theta.reshape(16, 66), joints)
    torch.testing.assert_close(bx0 + (bdirs @ beta.repeat_interleave(8, 0)[..., None])[..., 0], btarget)
    got = shape_from_joints(theta, joints.reshape(2, 8, 22, 3), render)
    assert got.shape == (2, 8, 10) and bool((got[:, :1] == got).all())  # one shape per window
    # fitted to bones: moving the whole skeleton changes nothing
    shift = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    torch.testing.assert_close(shape_from_joints(theta, joints.reshape(2, 8, 22, 3) + shift, render), got)

    def joint_error(b):  # mean joint distance (m) of the shape b (2, 8, 10) from the true joints
        x = render(theta.reshape(16, 66), b.reshape(16, 10))[0]
        return float((x - joints).norm(dim=-1).mean())

    # the joints barely constrain the higher shape components (the ridge keeps them small), but the
    # fitted shape reproduces the joints to millimetres (the bones do not see where the pelvis sits),
    # against centimetres for the mean shape
    assert joint_error(got) < 5e-3 and 5 * joint_error(got) < joint_error(torch.zeros_like(got))
    per_frame = shape_from_joints(theta, joints.reshape(2, 8, 22, 3), render, per_window=False)
    assert not torch.equal(per_frame[:, :1].expand_as(per_frame), per_frame) and joint_error(per_frame) < 5e-3
    mask = torch.ones(2, 8, dtype=torch.bool)
    mask[:, 4:] = False  # frames off the mask do not count
    noisy = joints.reshape(2, 8, 22, 3).clone()
    noisy[:, 4:] += 0.3
    torch.testing.assert_close(shape_from_joints(theta, noisy, render, mask)[:, 0],
                               shape_from_joints(theta[:, :4], noisy[:, :4], render)[:, 0])


def test_two_stage_forward_is_mapper_then_ik():
    est = tiny_two_stage()
    meas = recording(12, seed=1)
    pn, rn, mn, frame = deploy_normalise(meas.positions[None], meas.rotations[None], meas.mask[None], 0)
    batch = {"positions": pn, "rotations": rn, "mask": mn, "frame_valid": frame.valid}
    with torch.no_grad():
        out = est(batch)
        inp = est.prepare(batch)
        m = est.net.mapper(inp["x"])
        ik = est.net.ik(joint_inputs_features(m["joints"], m["joint_rotations"]), m["joints"], m["joint_rotations"],
                        torch.ones(1, 12, 22, dtype=torch.bool), JointRenderer(est.body_model),
                        frame_mask=inp["frame_valid"])
    torch.testing.assert_close(out["theta"], ik["theta"])
    torch.testing.assert_close(out["mapper"]["joints"], m["joints"])
    assert out["pelvis"].shape == (1, 12, 3) and out["history"][-1]["positions"].shape == (1, 12, 12, 3)
    with pytest.raises(InputError, match="not trained as a whole"):
        estimator_loss(est, out, batch, LossConfig())


def test_combine_round_trip_and_wrong_kinds(tmp_path):
    torch.manual_seed(0)
    mapper = build_estimator(ModelConfig(**MAPPER)).eval()
    ik = build_estimator(ModelConfig(**IK)).eval()
    save_checkpoint(tmp_path / "m", mapper)
    save_checkpoint(tmp_path / "i", ik)
    est, training = combine_two_stage(tmp_path / "m", tmp_path / "i")
    assert est.cfg.kind == "two_stage" and set(training) == {"mapper", "ik"}
    for k, v in mapper.net.state_dict().items():
        assert torch.equal(est.net.mapper.state_dict()[k], v)
    save_checkpoint(tmp_path / "ts", est, training=training)
    back, _ = load_checkpoint(tmp_path / "ts")
    for k, v in est.state_dict().items():
        assert torch.equal(back.state_dict()[k], v), k
    with pytest.raises(InputError, match="not a joint_mapper"):
        combine_two_stage(tmp_path / "i", tmp_path / "i")
    with pytest.raises(InputError, match="not an lgd_ik"):
        combine_two_stage(tmp_path / "m", tmp_path / "m")
    with pytest.raises(InputError, match="stages"):
        ModelConfig(kind="two_stage")


def test_bidirectional_mapper_runs_long_inputs_in_windows_of_its_training_length(tmp_path):
    torch.manual_seed(0)
    mapper = build_estimator(ModelConfig(**dict(MAPPER, causal=False, mapper_window=16))).eval()
    net, w = mapper.net, 16
    x = torch.randn(2, 50, net.cfg.input_dim)

    def plain(xs):
        return net.heads(net.rnn(xs)[0])[0]

    with torch.no_grad():
        out = net(x)["joints"]
        torch.testing.assert_close(net(x[:, :w])["joints"], plain(x[:, :w]))  # short input: one pass
        starts = [0, 8, 16, 24, 32, 34]  # hop w/2, the last window ends at the last frame
        for f in range(50):
            s = min(starts, key=lambda s: abs(f + 0.5 - (s + w / 2)))
            torch.testing.assert_close(out[:, f], plain(x[:, s:s + w])[:, f - s], msg=f"frame {f}")
        assert not torch.allclose(out, plain(x), atol=1e-4)  # not the whole-sequence pass
    # combine gives a BiRNN mapper the window it was trained on; a causal mapper has none
    ik = build_estimator(ModelConfig(**IK)).eval()
    save_checkpoint(tmp_path / "i", ik)
    bi = build_estimator(ModelConfig(**dict(MAPPER, causal=False))).eval()
    save_checkpoint(tmp_path / "bi", bi, data={"window": 24})
    save_checkpoint(tmp_path / "uni", build_estimator(ModelConfig(**MAPPER)).eval(), data={"window": 24})
    est, _ = combine_two_stage(tmp_path / "bi", tmp_path / "i")
    assert est.cfg.mapper_config.mapper_window == 24 and est.net.mapper.cfg.window == 24
    est, _ = combine_two_stage(tmp_path / "uni", tmp_path / "i")
    assert est.cfg.mapper_config.mapper_window == 0
    with pytest.raises(InputError, match="mapper_window"):
        ModelConfig(**dict(MAPPER, mapper_window=-1))


def test_combine_cli(tmp_path, capsys):
    from empose_core.cli.main import main

    torch.manual_seed(0)
    save_checkpoint(tmp_path / "m", build_estimator(ModelConfig(**MAPPER)))
    save_checkpoint(tmp_path / "i", build_estimator(ModelConfig(**IK)))
    assert main(["model", "combine", "--mapper", str(tmp_path / "m"), "--ik", str(tmp_path / "i"),
                 "--out", str(tmp_path / "ts"), "--float16"]) == 0
    assert "two_stage" in capsys.readouterr().out
    est, info = load_checkpoint(tmp_path / "ts")
    assert est.cfg.kind == "two_stage" and info["weights"]["dtype"] == "float16"
    assert main(["model", "combine", "--mapper", str(tmp_path / "i"), "--ik", str(tmp_path / "i"),
                 "--out", str(tmp_path / "bad")]) == 2
    assert "not a joint_mapper" in capsys.readouterr().err


def test_perturb_joints_is_seeded():
    j = torch.zeros(2, 3, 22, 3)
    r = torch.eye(3).expand(2, 3, 22, 3, 3)
    a = perturb_joints(j, r, 0.01, 0.05, torch.Generator().manual_seed(1))
    b = perturb_joints(j, r, 0.01, 0.05, torch.Generator().manual_seed(1))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a[0], j)


# ------------------------------------------------------------------------------------------------
# streaming


@pytest.mark.parametrize("analytic_init", [False, True])
def test_two_stage_streaming_equals_library_estimator_per_frame(analytic_init):
    est = tiny_two_stage(analytic_init=analytic_init)
    off = random_subject_offsets(4)
    meas = recording(30, seed=3, offsets=off)
    mask = meas.mask.clone()
    mask[8:16, 5] = False
    se = StreamingEstimator(est, calibration=off, shape_warmup_s=math.inf, transition_frames=0)
    outs = stream(se, frames_of(meas, mask=mask))
    assert all(o.valid and o.path == "two_stage" for o in outs)
    theta, beta, _, _ = library_per_frame(est, meas, mask, off)
    torch.testing.assert_close(stacked(outs, "pose")[:, 1:].reshape(-1, 63), theta[:, 3:], atol=2e-5, rtol=0)
    torch.testing.assert_close(stacked(outs, "betas"), beta, atol=2e-5, rtol=2e-6)  # untrained: |beta| ~ 30


@pytest.mark.parametrize("analytic_init", [False, True])
def test_two_stage_streaming_equals_run_offline(analytic_init):
    est = tiny_two_stage(analytic_init=analytic_init)
    meas = recording(60, seed=5)
    mask = meas.mask.clone()
    rng = np.random.default_rng(0)
    mask[torch.as_tensor(rng.random(mask.shape) < 0.1)] = False
    stamps = np.arange(60) / RATE
    stamps[30:] += 1.0  # a gap: reset
    meas = SensorMeasurements(meas.positions, meas.rotations, mask, meas.names)
    kw = dict(shape_warmup_s=0.2, transition_frames=3)
    outs = stream(StreamingEstimator(est, **kw), frames_of(meas, stamps))
    res = StreamingEstimator(est, **kw).run_offline(meas, stamps, chunk=16)
    assert [o.valid for o in outs] == res.valid.tolist()
    assert_outputs_close(outs, res, atol=3e-5)


def test_bidirectional_mapper_and_single_stages_cannot_stream():
    torch.manual_seed(0)
    cfg = ModelConfig(kind="two_stage", sensors="12", stages={"mapper": dict(MAPPER, causal=False), "ik": IK})
    with pytest.raises(InputError, match="bidirectional"):
        StreamingEstimator(build_estimator(cfg).eval())
    with pytest.raises(InputError, match="one stage of the two-stage"):
        StreamingEstimator(build_estimator(ModelConfig(**MAPPER)).eval())


def test_fallback_takes_over_while_sensors_are_missing_with_a_bounded_hand_over():
    primary = tiny_estimator("12", seed=2)
    two = tiny_two_stage(seed=4)
    meas = recording(60, seed=13)
    mask = meas.mask.clone()
    mask[20:35, 7] = False
    n = 4
    fb = TwoStageFallback(two, mode="replace", transition_frames=0)
    se = StreamingEstimator(primary, fallback=fb, transition_frames=n)
    outs = stream(se, frames_of(meas, mask=mask))
    paths = [o.path for o in outs]
    assert paths[19] == "lgd_rnn" and paths[20:23] == ["blend"] * 3 and paths[23:35] == ["fallback"] * 12
    assert paths[35:38] == ["blend"] * 3 and paths[38] == "lgd_rnn"
    assert se.stats.fallback_frames == 15 and fb.stream.stats.frames == 60  # observed every frame
    # the fallback's frames are the two-stage stream's own estimates (warm state from frame 0)
    alone = stream(StreamingEstimator(two, transition_frames=0), frames_of(meas, mask=mask))
    assert_outputs_close(outs[25:35], alone[25:35], atol=1e-6)
    # hand-over: the first frame moves 1/n of the way from the last output to the new path (docs/two-stage.md)
    raw = stream(StreamingEstimator(primary, fallback=TwoStageFallback(two, mode="replace", transition_frames=0),
                                    transition_frames=0), frames_of(meas, mask=mask))
    # (per joint: slerp of the local rotations, so the angle moved is 1/n of the angular gap; the
    # translation and the shape move 1/n of their gaps)
    rot = lambda o: axis_angle_to_matrix(o.pose)  # noqa: E731
    gap = geodesic_angle(rot(raw[20]), rot(outs[19]))
    step = geodesic_angle(rot(outs[20]), rot(outs[19]))
    assert float(gap.max()) > 1e-2
    torch.testing.assert_close(step, gap / n, atol=1e-4, rtol=1e-3)
    gap_t = float((raw[20].trans - outs[19].trans).norm())
    assert float((outs[20].trans - outs[19].trans).norm()) == pytest.approx(gap_t / n, rel=1e-4)


def test_fill_mode_streaming_equals_the_denoised_library_model_per_frame():
    from empose_core.models.denoised import DenoisedEstimator

    primary = tiny_estimator("12", seed=2)
    two = tiny_two_stage(seed=4)
    off = random_subject_offsets(4)
    meas = recording(40, seed=13, offsets=off)
    mask = meas.mask.clone()
    mask[10:25, 7] = False
    mask[15:20, 3] = False
    mask[30:33, 0] = False  # the back sensor: the reference is held, and its reading filled in
    kw = dict(calibration=off, shape_warmup_s=math.inf, transition_frames=0)
    fb = TwoStageFallback(two, fill_weight=0.5, **kw)
    se = StreamingEstimator(primary, fallback=fb, **kw)
    outs = stream(se, frames_of(meas, mask=mask))
    missing = (~mask).any(-1).tolist()
    assert [o.path for o in outs] == ["filled" if m else "lgd_rnn" for m in missing]
    assert se.stats.fallback_frames == sum(missing) == 18 and all(o.valid for o in outs)
    theta, beta, _, _ = library_per_frame(DenoisedEstimator(primary, two, 0.5), meas, mask, off)
    torch.testing.assert_close(stacked(outs, "pose")[:, 1:].reshape(-1, 63), theta[:, 3:], atol=5e-5, rtol=0)
    torch.testing.assert_close(stacked(outs, "betas"), beta, atol=5e-5, rtol=2e-6)
    # the estimate stays the primary's own: the same frames without the fill-in, changed frames with it
    plain = stream(StreamingEstimator(primary, **kw), frames_of(meas, mask=mask))
    assert_outputs_close(outs[:10], plain[:10], atol=0)
    assert not torch.allclose(stacked(outs[10:25], "joints"), stacked(plain[10:25], "joints"), atol=1e-4)
    # weight 0: no change at all
    zero = stream(StreamingEstimator(primary, fallback=TwoStageFallback(two, fill_weight=0.0, **kw), **kw),
                  frames_of(meas, mask=mask))
    assert_outputs_close(zero, plain, atol=0)
    # replace mode offers no fill-in: the primary's core stays the plain one
    assert StreamingEstimator(primary, fallback=TwoStageFallback(two, mode="replace"))._fill_in is False
    assert se._fill_in is True
    with pytest.raises(InputError, match="fallback mode"):
        TwoStageFallback(two, mode="swap")
    with pytest.raises(InputError, match="fill_weight"):
        TwoStageFallback(two, fill_weight=2.0)


@pytest.mark.parametrize("mode", ["fill", "replace"])
def test_random_masks_with_the_fallback_never_give_nan(mode):
    primary = tiny_estimator("12", seed=2)
    se = StreamingEstimator(primary, fallback=TwoStageFallback(tiny_two_stage(seed=4), mode=mode))
    meas = recording(50, seed=9)
    rng = np.random.default_rng(1)
    mask = torch.as_tensor(rng.random((50, 12)) > 0.3)
    pos = torch.where(mask[..., None], meas.positions, torch.full_like(meas.positions, float("nan")))
    outs = stream(se, frames_of(SensorMeasurements(pos, meas.rotations, mask, meas.names)))
    for o in outs:
        for k in ("pose", "betas", "joints", "joint_orientations", "trans"):
            assert bool(torch.isfinite(getattr(o, k)).all()), (o.reason, k)
    assert se.stats.fallback_frames > 0


def test_fallback_model_must_be_two_stage():
    with pytest.raises(InputError, match="not a two_stage"):
        TwoStageFallback(tiny_estimator("12"))


def test_eval_runs_a_two_stage_checkpoint(tmp_path):
    from empose_core.cli.main import main
    from empose_core.evaluate.protocol import evaluate

    save_checkpoint(tmp_path / "ts", tiny_two_stage())
    data = tmp_path / "data"
    assert main(["simulate", "--out", str(data), "--subjects", "1", "--seed", "3", "--actions", "walking",
                 "--minutes-per-action", "0.07", "--quiet"]) == 0
    res = evaluate(data, [str(tmp_path / "ts")], protocol="deploy")
    r = next(iter(res.values()))
    assert r.model["kind"] == "two_stage" and np.isfinite(r.pooled().mpjpe_mm).all()
    # batched chunks (the default) equal one sequence at a time
    one = next(iter(evaluate(data, [str(tmp_path / "ts")], protocol="deploy", batch=False).values()))
    np.testing.assert_allclose(one.pooled().mpjpe_mm, r.pooled().mpjpe_mm, atol=1e-3)
    save_checkpoint(tmp_path / "m", build_estimator(ModelConfig(**MAPPER)))
    with pytest.raises(InputError, match="one stage of the two-stage"):
        evaluate(data, [str(tmp_path / "m")], protocol="deploy")


def test_two_stage_with_a_bidirectional_mapper_is_evaluated_on_whole_sequences(tmp_path):
    from empose_core.cli.main import main
    from empose_core.evaluate.protocol import evaluate, is_chunked

    torch.manual_seed(0)
    offline = ModelConfig(kind="two_stage", sensors="12", stages={"mapper": dict(MAPPER, causal=False), "ik": IK})
    assert offline.is_offline_only and not is_chunked(offline, "deploy")
    assert not tiny_two_stage().cfg.is_offline_only and is_chunked(tiny_two_stage().cfg, "deploy")
    assert ModelConfig(**dict(MAPPER, causal=False)).is_offline_only and not ModelConfig(**MAPPER).is_offline_only
    save_checkpoint(tmp_path / "bi", build_estimator(offline).eval())
    data = tmp_path / "data"
    assert main(["simulate", "--out", str(data), "--subjects", "1", "--seed", "3", "--actions", "walking",
                 "--minutes-per-action", "0.07", "--quiet"]) == 0
    # whole sequences: the chunk length does not matter (a chunked run would restart the backward
    # direction at every chunk boundary)
    a = next(iter(evaluate(data, [str(tmp_path / "bi")], protocol="deploy", chunk=16).values()))
    b = next(iter(evaluate(data, [str(tmp_path / "bi")], protocol="deploy", chunk=256).values()))
    np.testing.assert_allclose(a.pooled().mpjpe_mm, b.pooled().mpjpe_mm, atol=1e-4)
    assert any("bidirectional" in w for w in a.warnings)


def test_denoising_figure_draws_a_frame_with_a_missing_sensor(tmp_path):
    from empose_core.cli.main import main
    from empose_core.evaluate.protocol import evaluate
    from empose_core.visualize.denoising import denoising_figure, pick_frame

    save_checkpoint(tmp_path / "ts", tiny_two_stage())
    save_checkpoint(tmp_path / "lgd", tiny_estimator("12"))
    data = tmp_path / "data"
    assert main(["simulate", "--out", str(data), "--subjects", "1", "--seed", "3", "--actions", "walking",
                 "--minutes-per-action", "0.1", "--noise", "realistic_dropouts", "--quiet"]) == 0
    res = evaluate(data, [str(tmp_path / "lgd"), str(tmp_path / "ts")], labels=["LGD RNN", "2-stage"],
                   protocol="deploy")
    seq, frame = pick_frame(res)
    s = res["LGD RNN"].sequences[0]
    assert s.missing[frame]
    info = denoising_figure(res, data, tmp_path / "fig.png")
    assert Path(info["path"]).stat().st_size > 5000 and 1 <= len(info["missing"]) <= 2
    assert set(info["mpjpe_mm"]) == set(res)
    assert (info["sequence"], info["frame"]) == (seq, frame)
    with pytest.raises(InputError, match="at least two"):
        pick_frame({"a": res["LGD RNN"]})


def test_ik_training_on_the_mapper_outputs(tmp_path):
    """data.ik_mapper: the IK's inputs are a frozen joint mapper's outputs on the batch's sensors; a
    checkpoint of another kind is refused by name; train.init_from starts from given weights."""
    from empose_core.cli.main import main
    from empose_core.models import load_checkpoint
    from empose_core.train.trainer import load_experiment_config, with_mapper_inputs

    torch.manual_seed(0)
    mapper = build_estimator(ModelConfig(**MAPPER)).eval()
    save_checkpoint(tmp_path / "m", mapper)
    save_checkpoint(tmp_path / "i", build_estimator(ModelConfig(**IK)).eval())
    batch = _windows({"ik_inputs": True}, window=6)  # the joint_mapper noise profile: dropouts too
    got = with_mapper_inputs(mapper, batch)
    want = mapper(batch)
    torch.testing.assert_close(got["ik_joints"], want["joints"])
    torch.testing.assert_close(got["ik_rotations"], want["joint_rotations"])
    assert not torch.equal(got["ik_joints"], batch["ik_joints"])  # not the noisy ground truth any more

    over = ["--set", "train.progress=false", "--set", "train.steps=1", "--set", "data.noise=realistic_dropouts"]
    assert main(["train", "--config", "two_stage_12_ik_smoke", "--out", str(tmp_path / "bad"), *over,
                 "--set", f"data.ik_mapper={tmp_path / 'i'}"]) == 2  # an lgd_ik checkpoint is no mapper
    # a smoke IK run, then a run initialised from it with a negligible step: the same weights
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--config", "two_stage_12_ik_smoke", "--out", str(a), *over,
                 "--set", f"data.ik_mapper={tmp_path / 'm'}"]) == 0
    assert main(["train", "--config", "two_stage_12_ik_smoke", "--out", str(b), *over, "--set", "train.lr=1e-12",
                 "--set", f"train.init_from={a}"]) == 0
    wa = dict(load_checkpoint(a / "checkpoints" / "best")[0].net.named_parameters())
    wb = dict(load_checkpoint(b / "checkpoints" / "last")[0].net.named_parameters())
    assert wa.keys() == wb.keys() and all(torch.allclose(wa[k], wb[k], atol=1e-6) for k in wa)
    # (without init_from, b would be the seed's initial weights: an Adam step of a moves them by ~5e-4)
    assert main(["train", "--config", "lgd_rnn_6_smoke", "--out", str(tmp_path / "c"), *over,
                 "--set", f"train.init_from={a}"]) == 2  # another architecture: a clear error
    assert load_experiment_config("two_stage_12_ik").data.ik_mapper == ""
