"""The streaming estimator (empose_core.streaming) and the `empose bench models` suite (structure only)."""
from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from empose_core.bodymodel import BodyModel, default_body_model, load_body_model_file
from empose_core.errors import InputError
from empose_core.models import ModelConfig, build_estimator, shipped_checkpoints
from empose_core.models.lgd import reconstruction_loss
from empose_core.rotations import (axis_angle_to_matrix, geodesic_angle, matrix_to_axis_angle,
                                   matrix_to_quaternion)
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.normalisation import deploy_denormalise_targets, deploy_normalise, deploy_normalise_targets
from empose_core.sensors.offsets import random_subject_offsets
from empose_core.sensors.sets import SENSOR_NAMES, SENSOR_SET_6, SENSOR_TAGS
from empose_core.sensors.virtual import VirtualSensors
from empose_core.streaming import LeanRenderer, StreamingEstimator, TrackerInput

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_models import write_smplh_npz  # noqa: E402

RATE = 60.0


def tiny_estimator(sensors: str = "6", seed: int = 0, dtype=torch.float32, body_model=None, **kw):
    """An untrained LGD RNN of smoke size (results are compared, never judged)."""
    torch.manual_seed(seed)
    cfg = ModelConfig(kind=kw.pop("kind", "lgd_rnn"), sensors=sensors, rnn_hidden=16, hidden=16, num_blocks=1, **kw)
    return build_estimator(cfg, dtype=dtype, body_model=body_model).eval()


def motion(frames: int, seed: int = 0):
    """Smooth random motion with a turning, tilting root; returns pose (T, 22, 3), trans (T, 3), betas (10,)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64)[:, None] / RATE
    freq = 0.3 + torch.rand(1, 66, generator=g, dtype=torch.float64)
    phase = 6.28 * torch.rand(1, 66, generator=g, dtype=torch.float64)
    pose = 0.35 * torch.rand(1, 66, generator=g, dtype=torch.float64) * torch.sin(6.28 * freq * t + phase)
    pose[:, 1] += 1.5 * t[:, 0] - 0.5
    trans = torch.cat([0.5 * torch.sin(t), 0.9 + 0.05 * torch.cos(3 * t), 0.4 * t], -1)
    betas = torch.randn(10, generator=g, dtype=torch.float64).clamp(-2, 2)
    return pose.reshape(frames, 22, 3).float(), trans.float(), betas.float()


def recording(frames: int = 60, seed: int = 0, offsets=None):
    pose, trans, betas = motion(frames, seed)
    vs = VirtualSensors(default_body_model(10), "12")
    with torch.no_grad():
        m = vs.measurements(pose[None], betas, trans[None], offsets=offsets)
    return SensorMeasurements(m.positions[0], m.rotations[0], m.mask[0], m.names)


def frames_of(meas: SensorMeasurements, stamps=None, mask=None, names=True):
    t = meas.positions.shape[0]
    stamps = np.arange(t) / RATE if stamps is None else stamps
    mask = meas.mask if mask is None else mask
    return [TrackerInput(float(stamps[i]), meas.positions[i], meas.rotations[i], mask[i],
                         meas.names if names else None) for i in range(t)]


def stream(se: StreamingEstimator, frames):
    return [se.step(f) for f in frames]


def stacked(outs, key):
    return torch.stack([getattr(o, key) for o in outs])


def assert_outputs_close(a, b, atol=1e-5):
    for key in ("pose", "betas", "joints", "joint_orientations", "trans"):
        x = stacked(a, key) if isinstance(a, list) else getattr(a, key)
        y = stacked(b, key) if isinstance(b, list) else getattr(b, key)
        torch.testing.assert_close(x, y, atol=atol, rtol=0, msg=lambda m: f"{key}: {m}")


# ------------------------------------------------------------------------------------------------
# lean renderer and its closed-form gradient


@pytest.mark.parametrize("sensors", ["6", "12"])
def test_lean_render_and_gradient_match_library_autograd(sensors):
    est = tiny_estimator(sensors, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    f64 = dict(generator=g, dtype=torch.float64)
    off_t = 0.02 * torch.randn(12, 3, **f64)
    off_r = axis_angle_to_matrix(0.2 * torch.randn(12, 3, **f64))
    lean = LeanRenderer(est, off_t, off_r)
    b, m = 5, len(est.active)
    theta = 0.6 * torch.randn(b, 66, **f64)
    theta[0, :6] = 0.0  # identity root and hip: the small-angle branches
    theta[1, 3:6] = 1e-5
    beta = torch.randn(b, 10, **f64)
    mask = torch.rand(b, m, generator=g) > 0.3
    pos = 0.3 * torch.randn(b, m, 3, **f64) * mask[..., None]
    rot = axis_angle_to_matrix(torch.randn(b, m, 3, **f64)) * mask[..., None, None]
    th, be = theta.clone().requires_grad_(True), beta.clone().requires_grad_(True)
    p, r, joints, pelvis = est.renderer(th, be, off_t.expand(b, 12, 3), off_r.expand(b, 12, 3, 3))
    g_th, g_be = torch.autograd.grad(reconstruction_loss(pos, rot, p, r, mask).sum(), [th, be])
    with torch.inference_mode():
        res = lean.render(theta, beta, pos, rot, mask, grad=True)
    torch.testing.assert_close(res.positions, p.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(res.rotations, r.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(res.joints, joints.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(res.joints[:, 0] - res.reference, pelvis.detach(), atol=1e-12, rtol=0)
    assert g_th.abs().max() > 0.1  # a real gradient, not zeros
    torch.testing.assert_close(res.grad_theta, g_th, atol=1e-10, rtol=1e-9)
    torch.testing.assert_close(res.grad_beta, g_be, atol=1e-10, rtol=1e-9)


def test_lean_gradient_with_pose_correctives(tmp_path):
    data = load_body_model_file(write_smplh_npz(tmp_path / "model.npz", num_vertices=1200, posedirs=True))
    bm = BodyModel(data, num_betas=10, dtype=torch.float64)
    assert bm.has_posedirs
    est = tiny_estimator("12", dtype=torch.float64, body_model=bm)
    lean = LeanRenderer(est)
    g = torch.Generator().manual_seed(2)
    theta = 0.5 * torch.randn(3, 66, generator=g, dtype=torch.float64)
    beta = torch.randn(3, 10, generator=g, dtype=torch.float64)
    pos = torch.randn(3, 12, 3, generator=g, dtype=torch.float64)
    rot = torch.randn(3, 12, 3, 3, generator=g, dtype=torch.float64)
    mask = torch.ones(3, 12, dtype=torch.bool)
    th, be = theta.clone().requires_grad_(True), beta.clone().requires_grad_(True)
    eye = torch.eye(3, dtype=torch.float64).expand(3, 12, 3, 3)
    p, r, _, _ = est.renderer(th, be, torch.zeros(3, 12, 3, dtype=torch.float64), eye)
    g_th, g_be = torch.autograd.grad(reconstruction_loss(pos, rot, p, r, mask).sum(), [th, be])
    res = lean.render(theta, beta, pos, rot, mask, grad=True)
    torch.testing.assert_close(res.grad_theta, g_th, atol=1e-10, rtol=1e-9)
    torch.testing.assert_close(res.grad_beta, g_be, atol=1e-10, rtol=1e-9)


# ------------------------------------------------------------------------------------------------
# streaming == the causal model evaluated offline


def library_per_frame(est, meas: SensorMeasurements, mask: torch.Tensor, off):
    """The library path: deploy-normalise the whole stream (causal), then ``Estimator.forward`` one
    frame at a time with the state carried; returns theta ``(T, 66)``, beta ``(T, 10)``, the batch
    and the normalisation frame."""
    pn, rn, mn, frame = deploy_normalise(meas.positions[None], meas.rotations[None], mask[None], 0)
    batch = {"positions": pn, "rotations": rn, "mask": mn, "frame_valid": frame.valid,
             "offset_t": off.means.float()[None], "offset_r": off.r.float()[None]}
    state, theta, beta = None, [], []
    with torch.no_grad():
        for t in range(pn.shape[1]):
            b = {k: (v if k.startswith("offset") else v[:, t:t + 1]) for k, v in batch.items()}
            out = est(b, state)
            state = out["state"]
            theta.append(out["theta"][0, 0])
            beta.append(out["beta"][0, 0])
    return torch.stack(theta), torch.stack(beta), batch, frame


def test_streaming_equals_library_estimator_on_the_same_frames():
    est = tiny_estimator("6")
    off = random_subject_offsets(4)
    meas = recording(50, seed=3, offsets=off)
    mask = meas.mask.clone()
    mask[10:20, 2] = False  # a missing arm sensor: zero-filled input, dropped from the gradient
    mask[25:30, 0] = False  # the back sensor: the reference frame is held
    se = StreamingEstimator(est, calibration=off, shape_warmup_s=math.inf, transition_frames=0)
    outs = stream(se, frames_of(meas, mask=mask))
    assert all(o.valid for o in outs)
    theta, beta, batch, frame = library_per_frame(est, meas, mask, off)
    with torch.no_grad():
        # one call over all frames with the shape averaging off is the same causal model
        est.net.cfg.average_shape = False
        whole = est(batch)
        est.net.cfg.average_shape = True
    torch.testing.assert_close(whole["theta"][0], theta, atol=1e-5, rtol=0)
    torch.testing.assert_close(stacked(outs, "pose")[:, 1:].reshape(-1, 63), theta[:, 3:], atol=1e-5, rtol=0)
    torch.testing.assert_close(stacked(outs, "betas"), beta, atol=1e-5, rtol=0)
    # root: world = H * normalised
    root_w = frame.rotations_to_world(axis_angle_to_matrix(theta[None, :, None, :3]))[0, :, 0]
    assert float(geodesic_angle(axis_angle_to_matrix(stacked(outs, "pose")[:, 0]), root_w).max()) < 1e-4


@pytest.mark.parametrize("shape_update", ["freeze", "ema"])
def test_streaming_equals_run_offline(shape_update):
    est = tiny_estimator("6")
    meas = recording(90, seed=5)
    mask = meas.mask.clone()
    rng = np.random.default_rng(0)
    mask[torch.as_tensor(rng.random(mask.shape) < 0.15)] = False
    mask[:3, 0] = False  # no back sensor yet: no reference
    stamps = np.arange(90) / RATE
    stamps[40:] += 1.0  # a gap: reset
    stamps[60] = stamps[59]  # repeated: rejected
    pos = meas.positions.clone()
    pos[70, 1] = float("nan")  # a NaN in a valid reading: invalid frame
    meas = SensorMeasurements(pos, meas.rotations, mask, meas.names)
    kw = dict(shape_warmup_s=0.25, shape_update=shape_update, shape_ema_tau_s=0.2, transition_frames=3)
    outs = stream(StreamingEstimator(est, **kw), frames_of(meas, stamps))
    res = StreamingEstimator(est, **kw).run_offline(meas, stamps, chunk=16)
    assert [o.valid for o in outs] == res.valid.tolist()
    assert [o.reason for o in outs] == res.reasons
    assert [o.path for o in outs] == res.paths
    assert {"no_reference", "non_finite", "timestamp_repeated"} <= {r.split(":")[0] for r in res.reasons}
    assert "blend" in res.paths
    assert_outputs_close(outs, res, atol=2e-5)
    torch.testing.assert_close(torch.tensor([o.confidence for o in outs]), res.confidence, atol=1e-5, rtol=0)
    assert res.stats.gap_resets == 1 and res.stats.rejected_timestamps == {"timestamp_repeated": 1}


def test_run_offline_accepts_tracker_frames_and_fps():
    est = tiny_estimator("6")
    meas = recording(20, seed=1)
    a = StreamingEstimator(est).run_offline(meas, fps=RATE)
    b = StreamingEstimator(est).run_offline(frames_of(meas))
    assert_outputs_close(a, b, atol=1e-6)
    with pytest.raises(InputError, match="timestamps"):
        StreamingEstimator(est).run_offline(meas)


# ------------------------------------------------------------------------------------------------
# resets, invalid frames, robustness


def test_gap_resets_state_normaliser_and_shape():
    est = tiny_estimator("6")
    meas = recording(60, seed=7)
    stamps = np.arange(60) / RATE
    stamps[30:] += 0.8  # longer than reset_gap_s = 0.5
    se = StreamingEstimator(est, shape_warmup_s=0.2)
    outs = stream(se, frames_of(meas, stamps))
    assert se.stats.gap_resets == 1 and se.stats.resets == 1
    fresh = StreamingEstimator(est, shape_warmup_s=0.2)
    after = stream(fresh, frames_of(meas, stamps)[30:])
    assert_outputs_close(outs[30:], after, atol=1e-6)
    # without the gap the state is carried: different outputs
    carried = stream(StreamingEstimator(est, shape_warmup_s=0.2), frames_of(meas))
    assert (stacked(carried[30:], "pose") - stacked(after, "pose")).abs().max() > 1e-3


def test_explicit_reset_equals_fresh_estimator():
    est = tiny_estimator("6")
    meas = recording(30, seed=8)
    se = StreamingEstimator(est)
    stream(se, frames_of(meas)[:20])
    se.reset()
    again = stream(se, frames_of(meas))  # earlier timestamps are accepted after reset()
    assert_outputs_close(again, stream(StreamingEstimator(est), frames_of(meas)), atol=1e-6)
    assert se.stats.resets == 1 and not se.stats.rejected_timestamps


def test_all_sensors_invalid_gives_invalid_finite_estimate():
    est = tiny_estimator("6")
    meas = recording(10, seed=2)
    se = StreamingEstimator(est)
    nothing = torch.zeros(12, dtype=torch.bool)
    first = se.step(TrackerInput(0.0, meas.positions[0] * float("nan"), meas.rotations[0], nothing, meas.names))
    assert not first.valid and first.reason == "no_valid_sensors" and first.confidence == 0.0
    assert all(bool(torch.isfinite(getattr(first, k)).all()) for k in ("pose", "joints", "trans", "betas"))
    torch.testing.assert_close(first.trans, torch.zeros(3))  # the rest pose at the origin
    ok = [se.step(f) for f in frames_of(meas)[1:5]]
    held = se.step(TrackerInput(5 / RATE, meas.positions[5], meas.rotations[5], nothing, meas.names))
    assert not held.valid and held.path == "none"
    torch.testing.assert_close(held.joints, ok[-1].joints)  # the last valid estimate is held
    assert se.stats.invalid == {"no_valid_sensors": 2} and se.stats.valid == 4


def test_diverging_network_output_is_invalid_and_resets():
    est = tiny_estimator("6")
    meas = recording(12, seed=2)
    se = StreamingEstimator(est)
    fr = frames_of(meas)
    ok = stream(se, fr[:4])
    huge = se.step(TrackerInput(fr[4].timestamp, meas.positions[4] * 1e37, meas.rotations[4], None, meas.names))
    assert not huge.valid and huge.reason.startswith("model_output") and se.stats.invalid == {"model_output": 1}
    torch.testing.assert_close(huge.joints, ok[-1].joints)
    after = stream(se, fr[5:])
    assert all(o.valid for o in after)
    assert_outputs_close(after, stream(StreamingEstimator(est), fr[5:]), atol=1e-6)  # a clean restart


def test_no_reference_until_the_back_sensor_is_seen():
    est = tiny_estimator("6")
    meas = recording(10, seed=2)
    mask = meas.mask.clone()
    mask[:4, 0] = False
    outs = stream(StreamingEstimator(est), frames_of(meas, mask=mask))
    assert [o.reason for o in outs[:4]] == ["no_reference"] * 4
    assert all(o.valid for o in outs[4:])


def test_random_masks_never_nan_and_sensors_coming_back_are_cross_faded():
    est = tiny_estimator("6")
    meas = recording(80, seed=9)
    rng = np.random.default_rng(1)
    mask = torch.as_tensor(rng.random((80, 12)) > 0.35)
    pos = torch.where(mask[..., None], meas.positions, torch.full_like(meas.positions, float("nan")))  # garbage
    garbage = SensorMeasurements(pos, meas.rotations, mask, meas.names)
    outs = stream(StreamingEstimator(est), frames_of(garbage))
    for o in outs:
        for k in ("pose", "betas", "joints", "joint_orientations", "trans"):
            assert bool(torch.isfinite(getattr(o, k)).all()), (o.reason, k)
        assert 0.0 <= o.confidence <= 1.0
    # two sensors drop for 10 frames and come back at frame 40
    mask = meas.mask.clone()
    mask[30:40, 2:4] = False
    raw = stream(StreamingEstimator(est, transition_frames=0), frames_of(meas, mask=mask))
    faded = stream(StreamingEstimator(est, transition_frames=4), frames_of(meas, mask=mask))
    assert [o.path for o in faded[40:45]] == ["blend", "blend", "blend", "lgd_rnn", "lgd_rnn"]
    jump_raw = float((raw[40].trans - raw[39].trans).norm())
    jump = float((faded[40].trans - faded[39].trans).norm())
    assert jump_raw > 1e-3
    assert jump == pytest.approx(jump_raw / 4, rel=1e-3)  # documented: the first frame moves 1/n of the way
    joint_raw = float((raw[40].joints - raw[39].joints).norm(dim=-1).max())
    assert float((faded[40].joints - faded[39].joints).norm(dim=-1).max()) < 0.6 * joint_raw
    assert_outputs_close(faded[43:], raw[43:], atol=1e-6)  # then the raw estimate again


def test_timestamps_backwards_or_repeated_are_rejected_and_counted(caplog):
    est = tiny_estimator("6")
    meas = recording(8, seed=4)
    fr = frames_of(meas)
    se = StreamingEstimator(est)
    with caplog.at_level(logging.WARNING, logger="empose.streaming"):
        a = [se.step(fr[i]) for i in (0, 1, 2)]
        back = se.step(fr[1])
        back2 = se.step(fr[0])
        rep = se.step(fr[2])
        rest = [se.step(fr[i]) for i in (3, 4)]
    assert not back.valid and back.reason == "timestamp_backwards"
    assert not rep.valid and rep.reason == "timestamp_repeated" and not back2.valid
    assert se.stats.rejected_timestamps == {"timestamp_backwards": 2, "timestamp_repeated": 1}
    assert se.stats.frames == 8 and se.stats.valid == 5
    warnings = [r for r in caplog.records if "rejected" in r.getMessage()]
    assert len(warnings) == 2  # once per cause
    torch.testing.assert_close(back.joints, a[-1].joints)
    clean = stream(StreamingEstimator(est), fr[:5])
    assert_outputs_close(a + rest, clean, atol=1e-6)  # the rejected frames changed nothing


def test_non_finite_and_non_unit_quaternion_readings():
    est = tiny_estimator("6")
    meas = recording(6, seed=6)
    quats = matrix_to_quaternion(meas.rotations)  # (x, y, z, w)
    fr = [TrackerInput(i / RATE, meas.positions[i], quats[i], None, meas.names) for i in range(6)]
    by_matrix = stream(StreamingEstimator(est), frames_of(meas))
    assert_outputs_close(stream(StreamingEstimator(est), fr), by_matrix, atol=1e-5)
    bad_q = quats[3].clone()
    bad_q[1] *= 1.5
    nan_p = meas.positions[4].clone()
    nan_p[2, 0] = float("inf")
    se = StreamingEstimator(est)
    outs = stream(se, fr[:3]) + [se.step(TrackerInput(3 / RATE, meas.positions[3], bad_q, None, meas.names)),
                                 se.step(TrackerInput(4 / RATE, nan_p, quats[4], None, meas.names))]
    assert outs[3].reason.startswith("bad_rotation") and outs[4].reason.startswith("non_finite")
    assert se.stats.invalid == {"bad_rotation": 1, "non_finite": 1}
    # bad_reading='sensor': only the sensor is dropped
    se = StreamingEstimator(est, bad_reading="sensor")
    outs = stream(se, fr[:3]) + [se.step(TrackerInput(3 / RATE, meas.positions[3], bad_q, None, meas.names))]
    assert outs[3].valid and se.stats.dropped_sensors == 1
    assert not bool(outs[3].sensors_valid[SENSOR_SET_6.index(SENSOR_NAMES[1])])
    # a non-orthonormal matrix and a NaN timestamp
    rot = meas.rotations[5].clone()
    rot[0] *= 2.0
    se = StreamingEstimator(est)
    assert se.step(TrackerInput(0.0, meas.positions[5], rot, None, meas.names)).reason.startswith("bad_rotation")
    assert se.step(TrackerInput(float("nan"), meas.positions[5], meas.rotations[5], None,
                                meas.names)).reason.startswith("non_finite")


def test_sensor_names_mapping_and_errors():
    est = tiny_estimator("6")
    meas = recording(12, seed=10)
    base = stream(StreamingEstimator(est), frames_of(meas))
    # reference tags as names, shuffled order: mapped by name
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(0))
    tags = [SENSOR_TAGS[i] for i in perm.tolist()]
    shuffled = [TrackerInput(i / RATE, meas.positions[i][perm], meas.rotations[i][perm], None, tags) for i in range(12)]
    assert_outputs_close(stream(StreamingEstimator(est), shuffled), base, atol=1e-6)
    # only the model's 6 sensors (extra sensors are ignored), unnamed in model order
    idx = torch.tensor(SENSOR_SET_6.indices)
    six = [TrackerInput(i / RATE, meas.positions[i][idx], meas.rotations[i][idx]) for i in range(12)]
    assert_outputs_close(stream(StreamingEstimator(est), six), base, atol=1e-6)
    # configured order, unnamed frames
    cfg = StreamingEstimator(est, sensors=list(SENSOR_SET_6.names))
    assert_outputs_close(stream(cfg, six), base, atol=1e-6)
    se = StreamingEstimator(est, sensors=list(SENSOR_NAMES))
    bad = list(SENSOR_NAMES)
    bad[3] = "left_toe"
    out = se.step(TrackerInput(0.0, meas.positions[0], meas.rotations[0], None, bad))
    assert not out.valid and out.reason.startswith("sensor_names") and "left_toe" in out.reason
    dup = list(SENSOR_NAMES)
    dup[3] = dup[2]
    assert se.step(TrackerInput(0.1, meas.positions[0], meas.rotations[0], None, dup)).reason.startswith("sensor_names")
    other = StreamingEstimator(est, sensors=list(SENSOR_SET_6.names))
    out = other.step(TrackerInput(0.0, meas.positions[0], meas.rotations[0], None, list(SENSOR_NAMES)))
    assert out.reason.startswith("sensor_names") and "configured" in out.reason
    out = StreamingEstimator(est).step(TrackerInput(0.0, meas.positions[0][:5], meas.rotations[0][:5]))
    assert out.reason.startswith("sensor_count")
    out = StreamingEstimator(est).step(TrackerInput(0.0, meas.positions[0], meas.rotations[0][:11], None, meas.names))
    assert out.reason.startswith("sensor_count")
    with pytest.raises(InputError, match="left_toe"):
        StreamingEstimator(est, sensors=bad)
    with pytest.raises(InputError, match="more than once"):
        StreamingEstimator(est, sensors=dup)
    with pytest.raises(InputError, match="root-proxy"):
        StreamingEstimator(est, sensors=["head", "left_lower_arm"])


def test_calibration_file_is_applied(tmp_path):
    est = tiny_estimator("6")
    meas = recording(10, seed=11)
    off_a, off_b = random_subject_offsets(1, "0001"), random_subject_offsets(2, "0002")
    path = tmp_path / "0001_offsets.npz"
    off_a.to_npz(path)
    from_file = stream(StreamingEstimator(est, calibration=str(path)), frames_of(meas))
    assert_outputs_close(from_file, stream(StreamingEstimator(est, calibration=off_a), frames_of(meas)), atol=1e-6)
    other = stream(StreamingEstimator(est, calibration=off_b), frames_of(meas))
    none = stream(StreamingEstimator(est), frames_of(meas))
    for x in (other, none):
        assert (stacked(from_file, "joints") - stacked(x, "joints")).abs().max() > 1e-3
    se = StreamingEstimator(est)
    se.set_calibration(off_a)
    assert_outputs_close(stream(se, frames_of(meas)), from_file, atol=1e-6)


def test_world_root_and_translation_are_recovered_exactly():
    """Model-independent: the GT normalised root and body, rendered and denormalised, give back the GT world
    root orientation, translation and joints."""
    bm = default_body_model(10)
    pose, trans, betas = motion(40, seed=12)
    off = random_subject_offsets(5)
    meas = recording(40, seed=12, offsets=off)
    pn, rn, mn, frame = deploy_normalise(meas.positions, meas.rotations, meas.mask, 0)
    root = axis_angle_to_matrix(pose[:, 0])
    pelvis = bm.rest_joints(betas[None])[0, 0] + trans
    root_n, pelvis_n = deploy_normalise_targets(root, pelvis, frame)
    root_back, pelvis_back = deploy_denormalise_targets(root_n, pelvis_n, frame)
    torch.testing.assert_close(root_back, root, atol=1e-5, rtol=0)
    torch.testing.assert_close(pelvis_back, pelvis, atol=1e-5, rtol=0)
    # the estimator's world outputs from the GT normalised estimate
    est = tiny_estimator("12")
    se = StreamingEstimator(est, calibration=off)
    theta_n = torch.cat([matrix_to_axis_angle(root_n), pose[:, 1:].reshape(40, 63)], -1)
    beta = betas.expand(40, 10)
    idx = se.active
    with torch.inference_mode():
        fin = se.lean.renderer.render(theta_n, beta, pn[:, idx], rn[:, idx], mn[:, idx])
        out = se._world(theta_n, beta, fin, frame.origin, frame.rotation, mn[:, idx], mn[:, 0])
    assert float(fin.pos_residual.max()) < 1e-5  # the render reproduces the sensors it came from
    torch.testing.assert_close(out["trans"], trans, atol=1e-5, rtol=0)
    assert float(geodesic_angle(axis_angle_to_matrix(out["pose"][:, 0]), root).max()) < 1e-4
    gt = bm.forward_joints(pose, betas.expand(40, 10), trans)
    torch.testing.assert_close(out["joints"], gt.joints[:, :22], atol=1e-5, rtol=0)
    torch.testing.assert_close(out["joint_orientations"], gt.joint_rotations[:, :22], atol=1e-5, rtol=0)
    assert float(out["confidence"].min()) > 0.99


@pytest.mark.skipif("lgd_rnn_12" not in shipped_checkpoints(), reason="no shipped lgd_rnn_12 checkpoint")
def test_shipped_model_recovers_the_world_pelvis_trajectory():
    bm = default_body_model(10)
    pose, trans, betas = motion(120, seed=12)
    off = random_subject_offsets(5)
    meas = recording(120, seed=12, offsets=off)
    outs = stream(StreamingEstimator("lgd_rnn_12", calibration=off), frames_of(meas))
    assert all(o.valid for o in outs)
    pelvis = bm.rest_joints(betas[None])[0, 0] + trans
    err = (stacked(outs, "joints")[:, 0] - pelvis).norm(dim=-1)
    assert float(err.mean()) < 0.15  # loose: a pilot checkpoint on synthetic motion (measured ~0.065 m)
    torch.testing.assert_close(stacked(outs, "joints")[:, 0], stacked(outs, "trans") + bm.rest_joints(
        stacked(outs, "betas"))[:, 0], atol=1e-5, rtol=0)  # pelvis = J0(betas) + trans


def test_fallback_hook_takes_over_while_sensors_are_missing():
    est = tiny_estimator("6")
    meas = recording(30, seed=13)
    mask = meas.mask.clone()
    mask[10:20, 6] = False
    calls = []

    def fallback(frame, primary):
        calls.append(primary.path)
        return type(primary)(primary.stamp, torch.zeros(22, 3), torch.zeros(10), primary.joints,
                             primary.joint_orientations, torch.tensor([0.0, 1.0, 0.0]), True, confidence=0.5)

    se = StreamingEstimator(est, fallback=fallback, transition_frames=2)
    outs = stream(se, frames_of(meas, mask=mask))
    assert calls == ["lgd_rnn"] * 10 and se.stats.fallback_frames == 10
    assert [o.path for o in outs[9:23]] == ["lgd_rnn", "blend"] + ["fallback"] * 9 + ["blend", "lgd_rnn", "lgd_rnn"]
    torch.testing.assert_close(outs[15].trans, torch.tensor([0.0, 1.0, 0.0]))
    assert outs[15].confidence == pytest.approx(0.5)

    def broken(frame, primary):
        raise RuntimeError("denoiser crashed")

    se = StreamingEstimator(est, fallback=broken, transition_frames=0)
    outs = stream(se, frames_of(meas, mask=mask))
    assert all(o.valid and o.path == "lgd_rnn" for o in outs) and se.stats.fallback_frames == 0


def test_shape_is_frozen_after_the_warm_up_or_follows_slowly():
    est = tiny_estimator("6")
    meas = recording(60, seed=14)
    warm = 0.25  # 15 frames at 60 Hz
    outs = stream(StreamingEstimator(est, shape_warmup_s=warm), frames_of(meas))
    betas = stacked(outs, "betas")
    free = stacked(stream(StreamingEstimator(est, shape_warmup_s=math.inf), frames_of(meas)), "betas")
    torch.testing.assert_close(betas[:15], free[:15], atol=1e-6, rtol=0)
    torch.testing.assert_close(betas[15:], free[:15].mean(0).expand(45, 10), atol=1e-5, rtol=0)
    ema = stacked(stream(StreamingEstimator(est, shape_warmup_s=warm, shape_update="ema", shape_ema_tau_s=0.5),
                         frames_of(meas)), "betas")
    steps = (ema[16:] - ema[15:-1]).abs().max()
    assert 0 < float(steps) < float((free[16:] - free[15:-1]).abs().max())  # moves, but slower than per-frame


def test_threads_are_restored_and_bad_options_rejected():
    est = tiny_estimator("6")
    meas = recording(3, seed=0)
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        se = StreamingEstimator(est, threads=1)
        se.step(frames_of(meas)[0])
        se.run_offline(meas, fps=RATE)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(old)
    for kw in ({"shape_update": "median"}, {"bad_reading": "ignore"}, {"reset_gap_s": -1.0}, {"threads": 0},
               {"transition_frames": -2}):
        with pytest.raises(InputError):
            StreamingEstimator(est, **kw)
    with pytest.raises(InputError, match="deploy"):
        StreamingEstimator(tiny_estimator("6", normalisation="paper"))
    with pytest.raises(InputError, match="future frames"):
        StreamingEstimator(tiny_estimator("6", kind="birnn"))


def test_compile_failure_falls_back_to_eager(monkeypatch, caplog):
    est = tiny_estimator("6")
    meas = recording(5, seed=1)

    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(torch, "compile", broken)
    with caplog.at_level(logging.WARNING, logger="empose.streaming"):
        se = StreamingEstimator(est, compile=True)
    assert not se.compiled and any("no C++ compiler" in r.getMessage() for r in caplog.records)
    assert_outputs_close(stream(se, frames_of(meas)), stream(StreamingEstimator(est), frames_of(meas)), atol=1e-6)


@pytest.mark.parametrize("kind", ["lgd", "resnet"])
def test_other_kinds_stream_like_they_run_offline(kind):
    est = tiny_estimator("6", kind=kind)
    meas = recording(20, seed=15)
    outs = stream(StreamingEstimator(est), frames_of(meas))
    assert outs[5].path == kind
    assert_outputs_close(outs, StreamingEstimator(est).run_offline(meas, fps=RATE), atol=2e-5)


def test_checkpoint_directory_loads(tmp_path):
    from empose_core.models import save_checkpoint

    est = tiny_estimator("6")
    save_checkpoint(tmp_path / "ckpt", est)
    meas = recording(5, seed=1)
    assert_outputs_close(stream(StreamingEstimator(str(tmp_path / "ckpt")), frames_of(meas)),
                         stream(StreamingEstimator(est), frames_of(meas)), atol=1e-6)


# ------------------------------------------------------------------------------------------------
# empose bench models


def test_bench_models_structure(capsys):
    from empose_core.bench.models import format_table, run_models_bench
    from empose_core.cli.main import build_parser, main

    assert build_parser().parse_args(["bench"]).suite == "models"  # the default suite
    res = run_models_bench(["lgd_rnn_6_smoke"], frames=8, offline_frames=40, reference_frames=16,
                           reference_stream_frames=2, threads=(1,))
    row = res["rows"][0]
    for key in ("stream_p50_ms", "stream_p99_ms", "offline_fps", "reference_style_offline_fps", "speedup",
                "peak_rss_mb"):
        assert row[key] > 0, key
    assert row["stream_p50_ms"] <= row["stream_p99_ms"] <= row["stream_max_ms"]
    assert row["weights"] == "untrained weights: timing only" and row["stream"]["1"]["invalid_frames"] == 0
    assert row["speedup"] == pytest.approx(row["offline_fps"] / row["reference_style_offline_fps"], rel=0.01)
    assert "untrained weights: timing only" in format_table(res)
    assert main(["bench", "models", "--models", "lgd_rnn_6_smoke", "--frames", "4", "--offline-frames", "16",
                 "--no-reference", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rows"][0]["model"] == "lgd_rnn_6_smoke" and "speedup" not in out["rows"][0]
    assert main(["bench", "models", "--models", "no_such_model", "--frames", "4"]) == 2
    res = run_models_bench(["lgd_rnn_6_smoke", "resnet_6_smoke"], frames=4, offline_frames=16, reference=False,
                           threads=(1,), int8=True)
    lgd, resnet = res["rows"]
    assert lgd["stream_int8_p50_ms"] <= lgd["stream_int8_p99_ms"] and set(lgd["int8_joint_diff_mm"]) == {
        "mean", "p99", "max"}
    assert resnet["int8"] is None and "stream_int8" not in resnet
    assert "int8 weights" in format_table(res)
    # --fill-in: the LGD model's stream with the denoiser filling in the missing forearm on every frame
    res = run_models_bench(["lgd_rnn_6_smoke", "resnet_6_smoke"], frames=4, offline_frames=16, reference=False,
                           threads=(1,), fill_in="two_stage_12")
    lgd, resnet = res["rows"]
    assert lgd["stream_fill"]["1"]["filled_frames"] == 4 and lgd["stream_fill_p50_ms"] <= lgd["stream_fill_p99_ms"]
    assert "stream_fill" not in resnet and "filling in left_lower_arm" in format_table(res)
