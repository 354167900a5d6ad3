"""Tests of empose_core.evaluate.metrics and empose_core.evaluate.tables (hand-computed cases)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from empose_core.errors import InputError
from empose_core.evaluate import metrics as M
from empose_core.evaluate.tables import OVERALL_NAME, MetricsTable, comparison_table
from empose_core.rotations import axis_angle_to_matrix, rotation_about_axis

PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
DT = torch.float64


def _joints(rng, F=5, J=22):
    return torch.as_tensor(rng.normal(size=(F, J, 3)) * 0.3, dtype=DT)


# ------------------------------------------------------------------------------------------
# joint sets
# ------------------------------------------------------------------------------------------

def test_joint_sets_by_name():
    names = M.BODY_JOINT_NAMES
    assert len(M.MPJPE_JOINTS) == 20
    assert 0 in M.MPJPE_JOINTS and 10 not in M.MPJPE_JOINTS and 11 not in M.MPJPE_JOINTS
    assert M.PA_FIT_JOINTS == tuple(range(22))
    assert [names[j] for j in M.MPJAE_JOINTS] == [
        "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "spine3", "neck",
        "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow",
        "right_elbow"]
    assert M.MPJAE_JOINTS == (1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19)


def test_joint_names_match_body_model():
    import empose_core.bodymodel as bm

    assert tuple(bm.SMPL_BODY_JOINT_NAMES) == M.BODY_JOINT_NAMES
    assert list(bm.SMPLH_PARENTS[:22]) == PARENTS


# ------------------------------------------------------------------------------------------
# MPJPE
# ------------------------------------------------------------------------------------------

def test_mpjpe_known_offset_is_5mm(rng):
    gt = _joints(rng)
    pred = gt + torch.tensor([0.003, 0.004, 0.0], dtype=DT)
    e = M.joint_position_errors(pred, gt)
    assert e.shape == (5, 20)
    np.testing.assert_allclose(e.numpy() * 1000, 5.0, atol=1e-9)
    mean, std = M.summarise(e * 1000)
    assert mean == pytest.approx(5.0, abs=1e-9) and std == pytest.approx(0.0, abs=1e-9)


def test_mpjpe_root_included_feet_excluded(rng):
    gt = _joints(rng)
    pred = gt.clone()
    pred[:, 10] += 1.0  # left foot
    pred[:, 11] -= 1.0  # right foot
    assert float(M.joint_position_errors(pred, gt).abs().max()) == 0.0
    pred[:, 0] += torch.tensor([0.0, 0.02, 0.0], dtype=DT)  # root, 20 mm
    e = M.joint_position_errors(pred, gt)
    np.testing.assert_allclose(e[:, 0].numpy(), 0.02, atol=1e-12)
    assert float(e[:, 1:].abs().max()) == 0.0


def test_pooled_std_is_np_std_of_all_entries(rng):
    a = torch.as_tensor(rng.random((7, 20)), dtype=DT)
    b = torch.as_tensor(rng.random((3, 20)) + 2.0, dtype=DT)
    mean, std = M.summarise([a, b])
    allv = np.concatenate([a.numpy().ravel(), b.numpy().ravel()])
    assert mean == pytest.approx(allv.mean(), rel=1e-12)
    assert std == pytest.approx(np.std(allv), rel=1e-12)
    # frame-weighted: not the mean of the two per-sequence means
    assert mean != pytest.approx(0.5 * (a.mean() + b.mean()).item(), rel=1e-3)
    assert M.summarise(torch.zeros(0, 20)) != M.summarise(torch.zeros(1, 20))
    assert all(math.isnan(v) for v in M.summarise(np.zeros((0, 20))))


def test_mpjpe_matches_numpy_reference(rng):
    pred, gt = _joints(rng, F=9), _joints(rng, F=9)
    e = M.joint_position_errors(pred, gt, M.MPJPE_JOINTS).numpy()
    p, g = pred.numpy(), gt.numpy()
    ref = np.zeros((9, 20))
    for f in range(9):
        for k, j in enumerate(M.MPJPE_JOINTS):
            ref[f, k] = math.sqrt(sum((p[f, j, c] - g[f, j, c]) ** 2 for c in range(3)))
    np.testing.assert_allclose(e, ref, rtol=1e-12)


# ------------------------------------------------------------------------------------------
# PA-MPJPE
# ------------------------------------------------------------------------------------------

def test_pa_mpjpe_invariant_to_similarity(rng):
    gt = _joints(rng, F=6)
    R = torch.as_tensor(Rotation.random(6, random_state=1).as_matrix(), dtype=DT)
    s = torch.as_tensor(rng.uniform(0.5, 2.0, size=6), dtype=DT)
    t = torch.as_tensor(rng.normal(size=(6, 3)), dtype=DT)
    pred = s[:, None, None] * (gt @ R.transpose(-1, -2)) + t[:, None, :]
    assert float(M.joint_position_errors(pred, gt).min()) > 1e-3  # not aligned before PA
    pa = M.pa_joint_position_errors(pred, gt)
    assert pa.shape == (6, 20)
    assert float(pa.max()) < 1e-9


def test_pa_mpjpe_equals_mpjpe_when_already_aligned(rng):
    from empose_core.geometry import procrustes_align

    gt, pred = _joints(rng, F=4), _joints(rng, F=4)
    aligned = procrustes_align(pred, gt, scale=True)  # optimal transform applied: fit is identity
    pa = M.pa_joint_position_errors(aligned, gt)
    mp = M.joint_position_errors(aligned, gt)
    assert float(mp.mean()) > 0.05
    np.testing.assert_allclose(pa.numpy(), mp.numpy(), atol=1e-9)


def test_pa_fit_on_22_eval_on_20(rng):
    gt = _joints(rng, F=3)
    pred = gt.clone()
    pred[:, 10] += 0.5  # a foot: not evaluated, but it is in the fit set
    assert float(M.joint_position_errors(pred, gt).max()) == 0.0
    pa = M.pa_joint_position_errors(pred, gt)
    assert float(pa.min()) > 1e-4  # the foot pulled the alignment off the other joints
    pa20 = M.pa_joint_position_errors(pred, gt, fit_joints=M.MPJPE_JOINTS)
    assert float(pa20.max()) < 1e-9


def test_pa_hand_computed_two_scale():
    # gt on the axes, pred = gt scaled by 2 -> aligned exactly; pred perturbed on one joint
    gt = torch.tensor([[[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=DT)
    pred = 2.0 * gt + 5.0
    pa = M.pa_joint_position_errors(pred, gt, fit_joints=[0, 1, 2, 3], eval_joints=[0, 1, 2, 3])
    assert float(pa.max()) < 1e-12
    mp = M.joint_position_errors(pred, gt, joints=[0])
    assert float(mp[0, 0]) == pytest.approx(5.0 * math.sqrt(3))


# ------------------------------------------------------------------------------------------
# MPJAE
# ------------------------------------------------------------------------------------------

def _local_rand(rng, F=4):
    return torch.as_tensor(rng.normal(size=(F, 22, 3)) * 0.4, dtype=DT)


def test_mpjae_30deg_on_hip_hits_hip_and_knee(rng):
    gt = _local_rand(rng)
    Rg = axis_angle_to_matrix(gt)
    Rp = Rg.clone()
    # 30 deg about an arbitrary axis applied to left_hip's local rotation (post-multiplied)
    Rp[:, 1] = Rg[:, 1] @ rotation_about_axis(torch.tensor([1.0, 2.0, -0.5], dtype=DT),
                                              math.radians(30.0))
    e = M.joint_angle_errors(Rp, Rg, PARENTS) * 180 / math.pi
    idx = {j: k for k, j in enumerate(M.MPJAE_JOINTS)}
    expect = np.zeros(15)
    expect[idx[1]] = 30.0  # left_hip
    expect[idx[4]] = 30.0  # left_knee (child); left_ankle/left_foot are not in the set
    np.testing.assert_allclose(e.numpy(), np.broadcast_to(expect, (4, 15)), atol=1e-7)


def test_mpjae_root_rotation_has_no_effect(rng):
    gt = _local_rand(rng)
    pred = gt.clone()
    pred[:, 0] = torch.tensor([0.3, -2.0, 0.9], dtype=DT)
    e = M.joint_angle_errors(pred, gt, PARENTS)
    assert float(e.max()) < 1e-7
    G = M.global_orientations(pred, PARENTS, root_identity=True)
    np.testing.assert_allclose(G[:, 0].numpy(), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    Gw = M.global_orientations(pred, PARENTS, root_identity=False)
    np.testing.assert_allclose(Gw[:, 0].numpy(), axis_angle_to_matrix(pred[:, 0]).numpy(), atol=1e-12)


def test_mpjae_90deg_on_excluded_joint_changes_only_descendants(rng):
    gt = _local_rand(rng)
    Rg = axis_angle_to_matrix(gt)
    Rp = Rg.clone()
    Rp[:, 9] = Rg[:, 9] @ rotation_about_axis("y", torch.tensor(math.pi / 2, dtype=DT))  # spine3
    joints = [j for j in M.MPJAE_JOINTS if j != 9]
    e = M.joint_angle_errors(Rp, Rg, PARENTS, joints=joints) * 180 / math.pi
    descendants = {12, 13, 14, 15, 16, 17, 18, 19}
    expect = np.array([90.0 if j in descendants else 0.0 for j in joints])
    np.testing.assert_allclose(e.numpy(), np.broadcast_to(expect, (4, len(joints))), atol=1e-7)
    # a joint excluded with all its descendants (left_ankle -> left_foot) leaves MPJAE at 0
    Rp2 = Rg.clone()
    Rp2[:, 7] = Rg[:, 7] @ rotation_about_axis("x", torch.tensor(math.pi / 2, dtype=DT))
    assert float(M.joint_angle_errors(Rp2, Rg, PARENTS).max()) < 1e-7
    e_all = M.joint_angle_errors(Rp2, Rg, PARENTS, joints=range(22)) * 180 / math.pi
    expect_all = np.array([90.0 if j in (7, 10) else 0.0 for j in range(22)])
    np.testing.assert_allclose(e_all.numpy(), np.broadcast_to(expect_all, (4, 22)), atol=1e-7)


def test_mpjae_matches_scipy_reference(rng):
    pred, gt = _local_rand(rng, F=6), _local_rand(rng, F=6)
    e = M.joint_angle_errors(pred, gt, PARENTS).numpy()

    def glob(aa):
        out = [Rotation.identity()]
        for j in range(1, 22):
            out.append(out[PARENTS[j]] * Rotation.from_rotvec(aa[j]))
        return out

    ref = np.zeros((6, 15))
    for f in range(6):
        gp, gg = glob(pred[f].numpy()), glob(gt[f].numpy())
        for k, j in enumerate(M.MPJAE_JOINTS):
            ref[f, k] = (gp[j].inv() * gg[j]).magnitude()
    np.testing.assert_allclose(e, ref, atol=1e-9)
    assert e.max() <= math.pi and e.min() >= 0


# ------------------------------------------------------------------------------------------
# jitter
# ------------------------------------------------------------------------------------------

def test_jitter_constant_velocity_is_zero():
    t = torch.arange(10, dtype=DT)[:, None, None] / 60.0
    p = torch.tensor([0.1, -0.2, 0.3], dtype=DT) + t * torch.tensor([1.0, 2.0, -3.0], dtype=DT)
    p = p.expand(10, 4, 3)
    j = M.jitter(p, 60.0)
    assert j.shape == (7, 4)
    assert float(j.abs().max()) < 1e-6


def test_jitter_of_cubic_is_6a():
    fps = 60.0
    a = torch.tensor([1.0, 2.0, 2.0], dtype=DT)  # |a| = 3 m/s^3 coefficient
    t = torch.arange(12, dtype=DT)[:, None, None] / fps
    p = (a * t ** 3 + 0.5 * t ** 2 - t).expand(12, 2, 3)  # lower orders add no third difference
    j = M.jitter(p, fps)
    np.testing.assert_allclose(j.numpy(), 18.0, rtol=1e-6)  # d3p/dt3 = 6 a, norm 18 m/s^3
    assert M.jitter(p[:3], fps).shape == (0, 2)


def test_jitter_window_mask():
    m = torch.tensor([True, True, True, True, False, True, True, True, True, True])
    assert M.jitter_window_mask(m).tolist() == [True, False, False, False, False, True, True]


# ------------------------------------------------------------------------------------------
# frame splits
# ------------------------------------------------------------------------------------------

def test_frame_splits_partition(rng):
    sm = torch.as_tensor(rng.random((50, 12)) > 0.05)
    sm[0] = True
    sm[1, 3] = False
    all_ = M.frame_split_mask(sm, "all")
    av = M.frame_split_mask(sm, "avail")
    mi = M.frame_split_mask(sm, "miss")
    assert all_.all() and all_.shape == (50,)
    assert not bool((av & mi).any())
    assert bool(((av | mi) == all_).all())
    assert bool(av[0]) and not bool(mi[0]) and bool(mi[1])
    assert 0 < int(av.sum()) < 50
    assert M.frame_split_mask(sm.int(), "avail").tolist() == av.tolist()
    with pytest.raises(InputError, match="split"):
        M.frame_split_mask(sm, "available")
    with pytest.raises(InputError, match="sensor_mask"):
        M.frame_split_mask(torch.full((3, 2), 0.5), "all")


# ------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------

def test_validation_errors_name_the_argument(rng):
    gt = _joints(rng)
    with pytest.raises(InputError, match="pred"):
        M.joint_position_errors(gt[:, :21], gt)
    bad = gt.clone()
    bad[2, 3, 1] = float("nan")
    with pytest.raises(InputError, match="pred.*NaN"):
        M.joint_position_errors(bad, gt)
    with pytest.raises(InputError, match="gt.*NaN"):
        M.pa_joint_position_errors(gt, bad)
    with pytest.raises(InputError, match="joints"):
        M.joint_position_errors(gt, gt, joints=[0, 22])
    with pytest.raises(InputError, match="pred_local"):
        M.joint_angle_errors(torch.zeros(3, 22, 3), torch.zeros(3, 21, 3), PARENTS)
    with pytest.raises(InputError, match="local_rot.*NaN"):
        M.joint_angle_errors(torch.full((3, 22, 3), float("nan")), torch.zeros(3, 22, 3), PARENTS)
    with pytest.raises(InputError, match="parents"):
        M.global_orientations(torch.zeros(3, 22, 3), [-1, 2] + PARENTS[2:])
    with pytest.raises(InputError, match="fps"):
        M.jitter(gt, 0)


# ------------------------------------------------------------------------------------------
# pose_metrics (needs the body model)
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def body_model(tmp_path_factory):
    from synthetic_models import write_smplh_npz

    from empose_core.bodymodel import BodyModel, load_body_model_file

    path = write_smplh_npz(tmp_path_factory.mktemp("bm") / "model.npz", num_vertices=600, num_betas=10)
    return BodyModel(load_body_model_file(path), num_betas=10, dtype=torch.float64)


def _poses(rng, F):
    return torch.as_tensor(rng.normal(size=(F, 66)) * 0.3, dtype=DT)


def test_pose_metrics_identical_is_zero(rng, body_model):
    gt = _poses(rng, 8)
    betas = torch.as_tensor(rng.normal(size=10) * 0.5, dtype=DT)
    e = M.pose_metrics(gt, betas, gt, betas, body_model, fps=30.0)
    assert e.mpjpe_mm.shape == (8, 20) and e.pa_mpjpe_mm.shape == (8, 20)
    assert e.mpjae_deg.shape == (8, 15) and e.jitter.shape == (5, 22)
    assert e.mpjpe_mm.max() < 1e-6 and e.pa_mpjpe_mm.max() < 1e-4 and e.mpjae_deg.max() < 1e-5
    np.testing.assert_allclose(e.jitter, e.gt_jitter, atol=1e-6)
    assert e.jitter.max() > 0


def test_pose_metrics_matches_direct_fk(rng, body_model):
    gt, pred = _poses(rng, 6), _poses(rng, 6)
    bg = torch.as_tensor(rng.normal(size=10), dtype=DT)
    bp = torch.as_tensor(rng.normal(size=(6, 10)), dtype=DT)
    e = M.pose_metrics(pred, bp, gt, bg, body_model)
    jp = body_model.forward_joints(pred.reshape(6, 22, 3), bp, None).joints[:, :22]
    jg = body_model.forward_joints(gt.reshape(6, 22, 3), bg.expand(6, 10), None).joints[:, :22]
    ref = np.linalg.norm((jp - jg).numpy()[:, list(M.MPJPE_JOINTS)], axis=-1) * 1000
    np.testing.assert_allclose(e.mpjpe_mm, ref, rtol=1e-9)
    ref_ae = M.joint_angle_errors(pred.reshape(6, 22, 3), gt.reshape(6, 22, 3), PARENTS) * 180 / math.pi
    np.testing.assert_allclose(e.mpjae_deg, ref_ae.numpy(), rtol=1e-9)
    assert e.jitter is None and e.frames == 6


def test_pose_metrics_root_orientation_counts_in_mpjpe_not_mpjae(rng, body_model):
    gt = _poses(rng, 4)
    pred = gt.clone()
    pred[:, :3] = gt[:, :3] + torch.tensor([0.0, 0.5, 0.0], dtype=DT)
    betas = torch.zeros(10, dtype=DT)
    e = M.pose_metrics(pred, betas, gt, betas, body_model)
    assert e.mpjae_deg.max() < 1e-5
    assert e.mpjpe_mm.mean() > 1.0
    assert e.mpjpe_mm[:, 0].max() < 1e-6  # trans = 0, same shape: the pelvis does not move
    assert e.pa_mpjpe_mm.max() < 1e-4  # a rigid root rotation is removed by Procrustes


def test_pose_metrics_frame_mask_and_pooling(rng, body_model):
    gt, pred = _poses(rng, 10), _poses(rng, 10)
    betas = torch.zeros(10, dtype=DT)
    sm = torch.ones(10, 12, dtype=torch.bool)
    sm[[2, 7], 4] = False
    mask = M.frame_split_mask(sm, "avail")
    full = M.pose_metrics(pred, betas, gt, betas, body_model, fps=60)
    part = M.pose_metrics(pred, betas, gt, betas, body_model, frame_mask=mask, fps=60)
    assert part.frames == 8 and part.total_frames == 10
    assert part.frame_indices.tolist() == [0, 1, 3, 4, 5, 6, 8, 9]
    np.testing.assert_allclose(part.mpjpe_mm, full.mpjpe_mm[mask.numpy()])
    np.testing.assert_allclose(part.mpjae_deg, full.mpjae_deg[mask.numpy()])
    # third differences touching frames 2 or 7 are dropped: of windows t..t+3 (t = 0..6) only t = 3
    assert part.jitter.shape == (1, 22)
    np.testing.assert_allclose(part.jitter, full.jitter[[3]])
    miss = M.pose_metrics(pred, betas, gt, betas, body_model,
                          frame_mask=M.frame_split_mask(sm, "miss"))
    pooled = M.concatenate_errors([part, miss])
    assert pooled.frames == 10
    assert M.summarise(pooled.mpjpe_mm) == pytest.approx(M.summarise(full.mpjpe_mm))


def test_pose_metrics_validation(rng, body_model):
    gt = _poses(rng, 4)
    b = torch.zeros(10, dtype=DT)
    bad = gt.clone()
    bad[1, 5] = float("nan")
    with pytest.raises(InputError, match="pred_pose.*NaN"):
        M.pose_metrics(bad, b, gt, b, body_model)
    with pytest.raises(InputError, match="gt_pose"):
        M.pose_metrics(gt, b, gt[:, :63], b, body_model)
    with pytest.raises(InputError, match="pred_pose has 4 frames but gt_pose has 3"):
        M.pose_metrics(gt, b, gt[:3], b, body_model)
    with pytest.raises(InputError, match="pred_betas"):
        M.pose_metrics(gt, torch.zeros(3, 10, dtype=DT), gt, b, body_model)
    with pytest.raises(InputError, match="frame_mask"):
        M.pose_metrics(gt, b, gt, b, body_model, frame_mask=torch.ones(5, dtype=torch.bool))


# ------------------------------------------------------------------------------------------
# tables
# ------------------------------------------------------------------------------------------

def _fake_errors(rng, F, offset, jit=True):
    return M.PoseErrors(
        mpjpe_mm=rng.random((F, 20)) * 10 + offset, pa_mpjpe_mm=rng.random((F, 20)) * 5 + offset,
        mpjae_deg=rng.random((F, 15)) * 3 + offset,
        jitter=rng.random((max(F - 3, 0), 22)) if jit else None,
        gt_jitter=rng.random((max(F - 3, 0), 22)) if jit else None,
        frame_indices=np.arange(F), total_frames=F + 2, fps=60.0 if jit else None)


def test_tables_text_csv_json_contain_the_numbers(rng):
    ea, eb = _fake_errors(rng, 30, 0.0), _fake_errors(rng, 10, 40.0)
    tab = MetricsTable.from_errors({"0402_arms_M": ea, "0402_walking_M": eb}, model="m", split="avail")
    pooled = np.concatenate([ea.mpjpe_mm.ravel(), eb.mpjpe_mm.ravel()])
    assert tab.overall.mpjpe_mm.mean == pytest.approx(pooled.mean())
    assert tab.overall.mpjpe_mm.std == pytest.approx(np.std(pooled))
    assert tab.overall.frames == 40 and tab.overall.total_frames == 44

    text = tab.to_text()
    lines = text.splitlines()
    assert "MPJPE" in lines[1] and "PA-MPJPE" in lines[1] and "MPJAE" in lines[1]
    assert "0402_arms_M (32)" in lines[2]
    assert f"{ea.mpjpe_mm.mean():.6g}" in lines[2] and f"{ea.mpjae_deg.std():.6g}" in lines[2]
    assert lines[4].split()[0] == "2" and OVERALL_NAME in lines[4]
    assert f"{pooled.mean():.6g}" in lines[4]

    rows = tab.to_csv().splitlines()
    assert rows[0].startswith("sequence,frames,total_frames,mpjpe_mm_mean,mpjpe_mm_std")
    assert rows[-1].startswith(OVERALL_NAME + ",40,44,")
    assert float(rows[-1].split(",")[3]) == pytest.approx(pooled.mean(), rel=1e-15)

    d = json.loads(tab.to_json())
    for key in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter", "frames", "sequences"):
        assert key in d
    assert d["mpjpe_mm"]["mean"] == pytest.approx(pooled.mean())
    assert d["sequences"]["0402_walking_M"]["mpjae_deg"]["std"] == pytest.approx(eb.mpjae_deg.std())
    assert d["sequences"]["0402_arms_M"]["frames"] == 30
    assert d["jitter"]["mean"] == pytest.approx(
        np.concatenate([ea.jitter.ravel(), eb.jitter.ravel()]).mean())
    back = MetricsTable.from_dict(d)
    assert back.to_dict() == d


def test_table_without_jitter_and_empty_split(rng):
    e = _fake_errors(rng, 5, 1.0, jit=False)
    empty = M.PoseErrors(np.zeros((0, 20)), np.zeros((0, 20)), np.zeros((0, 15)), None, None,
                         np.zeros(0, dtype=np.int64), 7)
    tab = MetricsTable.from_errors([("a", e), ("b", empty)])
    assert "jitter" not in tab.to_text()
    d = json.loads(tab.to_json())
    assert d["jitter"] is None and d["sequences"]["b"]["mpjpe_mm"]["mean"] is None
    assert d["mpjpe_mm"]["mean"] == pytest.approx(e.mpjpe_mm.mean())
    assert "nan" in tab.to_text().splitlines()[2]
    with pytest.raises(InputError, match="duplicate"):
        MetricsTable.from_errors([("a", e), ("a", e)])


def test_comparison_table(rng):
    t1 = MetricsTable.from_errors({"s": _fake_errors(rng, 20, 30.0)})
    t2 = MetricsTable.from_errors({"s": _fake_errors(rng, 20, 40.0)})
    txt = comparison_table({"BiRNN 6": t1, "LGD RNN 6": t2})
    lines = txt.splitlines()
    assert "MPJPE [mm]" in lines[0] and "MPJAE [deg]" in lines[0] and "jitter [m/s^3]" in lines[0]
    o = t2.overall
    assert lines[3].startswith("| LGD RNN 6")
    assert f"{o.mpjpe_mm.mean:.1f} ± {o.mpjpe_mm.std:.1f}" in lines[3]
    assert f"{o.mpjae_deg.mean:.1f} ± {o.mpjae_deg.std:.1f}" in lines[3]
    csv_rows = comparison_table({"a": t1, "b": t2}, fmt="csv").splitlines()
    assert csv_rows[2].startswith("b,20,")
    assert float(csv_rows[2].split(",")[2]) == pytest.approx(o.mpjpe_mm.mean)
