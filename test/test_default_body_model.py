"""The embedded default body model file (empose_core/assets/body/default_body.npz).

Most checks read the file with plain ``np.load`` (independent of the loader); the last ones go through
``empose_core.bodymodel`` (skipped if that module is absent).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

ASSET_DIR = Path(__file__).resolve().parents[1] / "empose_core" / "assets" / "body"
NPZ = ASSET_DIR / "default_body.npz"

# SMPL-H joint names and parents (body-models.md 1.3; finger order index, middle, pinky, ring, thumb).
_BODY = ["pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
         "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
         "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"]
_BODY_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
SMPLH_NAMES = list(_BODY)
SMPLH_PARENTS = list(_BODY_PARENTS)
for _side, _wrist in (("left", 20), ("right", 21)):
    for _finger in ("index", "middle", "pinky", "ring", "thumb"):
        for _k in (1, 2, 3):
            SMPLH_NAMES.append(f"{_side}_{_finger}{_k}")
            SMPLH_PARENTS.append(_wrist if _k == 1 else len(SMPLH_PARENTS) - 1)
J = {n: i for i, n in enumerate(SMPLH_NAMES)}


@pytest.fixture(scope="module")
def npz() -> dict[str, np.ndarray]:
    with np.load(NPZ, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def joints(npz) -> np.ndarray:
    """Rest joints of the mean shape (52, 3), metres."""
    return npz["J_regressor"].astype(np.float64) @ npz["v_template"].astype(np.float64)


def test_smplh_table_in_test_is_right():
    assert len(SMPLH_NAMES) == 52 and SMPLH_PARENTS[22:25] == [20, 22, 23]
    assert SMPLH_NAMES[28] == "left_pinky1" and SMPLH_NAMES[49] == "right_thumb1" and SMPLH_PARENTS[49] == 21


def test_files_present_and_small():
    assert NPZ.stat().st_size < 5e6
    assert "Apache License" in (ASSET_DIR / "LICENSE").read_text()
    notice = (ASSET_DIR / "NOTICE").read_text()
    assert "NAVER" in notice and "CC0" in notice and "make_default_body_model.py" in notice


def test_keys_and_shapes(npz):
    v = npz["v_template"].shape[0]
    assert v == 13718
    expected = {"v_template": (v, 3), "f": (27420, 3), "J_regressor": (52, v), "weights": (v, 52),
                "posedirs": (v, 3, 459), "shapedirs": (v, 3, 16), "kintree_table": (2, 52),
                "model_name": (), "joint_names": (52,)}
    assert {k: npz[k].shape for k in expected} == expected
    for k in ("v_template", "J_regressor", "weights", "posedirs", "shapedirs"):
        assert npz[k].dtype.kind == "f", k
        assert np.isfinite(npz[k]).all(), k
    f = npz["f"].astype(np.int64)
    assert f.min() == 0 and f.max() == v - 1
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()


def test_names_and_tree(npz):
    assert str(npz["model_name"]) == "empose-default-anny"
    assert "smpl" not in str(npz["model_name"]).lower()
    assert npz["joint_names"].tolist() == SMPLH_NAMES
    kt = npz["kintree_table"].astype(np.int64)
    assert kt[0, 0] == 4294967295  # uint32(-1), as in the AMASS file
    assert kt[0, 1:].tolist() == SMPLH_PARENTS[1:]
    assert kt[1].tolist() == list(range(52))


def test_posedirs_are_zero(npz):
    assert not np.any(npz["posedirs"])


def test_weights_and_regressor_rows(npz):
    w = npz["weights"].astype(np.float64)
    assert w.min() >= 0.0
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    assert (w.max(0) > 0.4).all()  # every joint drives some vertices (collars: MakeHuman blends them, 0.48)
    jr = npz["J_regressor"].astype(np.float64)
    np.testing.assert_allclose(jr.sum(1), 1.0, atol=1e-4)
    assert ((jr != 0).sum(1) >= 50).all()


def test_pelvis_at_origin_for_every_shape(npz, joints):
    assert np.abs(joints[0]).max() < 1e-4
    jshape = np.einsum("v,vck->ck", npz["J_regressor"][0].astype(np.float64), npz["shapedirs"].astype(np.float64))
    assert np.abs(jshape).max() < 1e-4


def test_axes_and_proportions(npz, joints):
    v = npz["v_template"].astype(np.float64)
    height = v[:, 1].max() - v[:, 1].min()
    assert 1.6 < height < 1.8
    assert -1.0 < v[:, 1].min() < -0.8  # feet below the pelvis (origin), y up
    assert joints[J["head"], 1] > joints[J["neck"], 1] > joints[J["spine3"], 1] > 0.2
    assert joints[J["left_hip"], 0] > 0.05 and joints[J["right_hip"], 0] < -0.05  # +x = subject's left
    for side in ("left", "right"):  # facing +z: the toes are in front of the ankles
        assert joints[J[f"{side}_foot"], 2] - joints[J[f"{side}_ankle"], 2] > 0.08
    np.testing.assert_allclose(joints[J["left_wrist"]] * [-1, 1, 1], joints[J["right_wrist"]], atol=2e-3)


def test_winding_is_outward(npz):
    v = npz["v_template"].astype(np.float64)
    f = npz["f"].astype(np.int64)
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0
    assert 0.04 < vol < 0.12  # m^3; negative for inward-facing triangles


def test_t_pose(joints):
    for side, sign in (("left", 1.0), ("right", -1.0)):
        s, e, w = (joints[J[f"{side}_{n}"]] for n in ("shoulder", "elbow", "wrist"))
        for a, b in ((s, e), (e, w), (s, w)):
            assert abs(b[1] - a[1]) < 0.03 and abs(b[2] - a[2]) < 0.03
        assert sign * w[0] > 0.5 and sign * (w[0] - e[0]) > 0.15 and sign * (e[0] - s[0]) > 0.15
        hand = [joints[J[f"{side}_{f}{k}"]] for f in ("index", "middle", "ring", "pinky") for k in (1, 2, 3)]
        assert np.ptp(np.array(hand)[:, 1]) < 0.02  # fingers 2-5 flat in a horizontal plane
        assert min(sign * h[0] for h in hand) > sign * w[0]
        # legs straight: hip, knee and ankle nearly collinear and vertical
        hip, knee, ankle = (joints[J[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        u, d = knee - hip, ankle - knee
        assert np.degrees(np.arccos(u @ d / np.linalg.norm(u) / np.linalg.norm(d))) < 3.0
        assert np.degrees(np.arccos(-(ankle - hip)[1] / np.linalg.norm(ankle - hip))) < 10.0


def test_shapedirs_scale(npz):
    sd = npz["shapedirs"].astype(np.float64)
    disp = np.linalg.norm(sd, axis=1)  # (V, 16): displacement per +1 beta, metres
    assert 0.01 < disp[:, 0].max() < 0.2 and 0.003 < disp[:, 0].mean() < 0.1  # centimetres
    assert (disp.max(0) > 5e-4).all() and (disp.max(0) < 0.2).all()
    energy = (sd ** 2).sum((0, 1))
    assert (np.diff(energy) <= 1e-12).all()  # sorted by variance
    assert energy[0] > 10 * energy[15]
    v = npz["v_template"].astype(np.float64)
    taller = v + sd[:, :, 0]
    assert (taller[:, 1].max() - taller[:, 1].min()) > (v[:, 1].max() - v[:, 1].min())  # +beta0 = taller


@pytest.mark.parametrize("a,b,t,expected", [
    ("left_elbow", "left_wrist", 0.5, "left_elbow"),  # middle of the left forearm
    ("right_elbow", "right_wrist", 0.5, "right_elbow"),
    ("left_shoulder", "left_elbow", 0.5, "left_shoulder"),
    ("right_shoulder", "right_elbow", 0.5, "right_shoulder"),
    ("left_hip", "left_knee", 0.5, "left_hip"),
    ("right_knee", "right_ankle", 0.5, "right_knee"),
    ("left_index2", "left_index3", 0.5, "left_index2"),
    ("right_thumb2", "right_thumb3", 0.5, "right_thumb2"),
    ("spine2", "spine3", 0.5, "spine2"),
    ("neck", "head", 0.1, "neck"),  # the upper neck belongs to the head bone in MakeHuman's rig
])
def test_dominant_skinning_joint(npz, joints, a, b, t, expected):
    v = npz["v_template"].astype(np.float64)
    w = npz["weights"]
    p = joints[J[a]] + t * (joints[J[b]] - joints[J[a]])
    near = np.argsort(np.linalg.norm(v - p, axis=1))[:20]
    dominant = w[near].argmax(1)
    assert (dominant == J[expected]).mean() >= 0.8, [SMPLH_NAMES[d] for d in dominant]


def test_top_of_head_is_skinned_to_head(npz):
    v = npz["v_template"].astype(np.float64)
    top = np.argsort(-v[:, 1])[:50]
    assert (npz["weights"][top].argmax(1) == J["head"]).all()


# ---- through the loader (empose_core.bodymodel) --------------------------------------------------

def _bodymodel():
    return pytest.importorskip("empose_core.bodymodel")


def test_loader_reads_it_fast():
    bmod = _bodymodel()
    best = float("inf")
    for _ in range(3):
        bmod.load_default_body_model_data.cache_clear()
        t0 = time.perf_counter()
        data = bmod.load_default_body_model_data()
        best = min(best, time.perf_counter() - t0)
    assert best < 0.5  # a load-time requirement of the issue
    assert data.model_type == "smplh" and data.num_betas == 16 and data.num_joints == 52
    assert data.name == "empose-default-anny"
    assert tuple(data.joint_names) == tuple(SMPLH_NAMES) == tuple(bmod.SMPLH_JOINT_NAMES)
    assert list(data.parents) == SMPLH_PARENTS == list(bmod.SMPLH_PARENTS)
    assert not data.has_posedirs


def test_loader_smpl_axis_conventions():
    """SMPL's joint-axis meanings hold on the default (T-pose, world-aligned joint frames)."""
    torch = pytest.importorskip("torch")
    bm = _bodymodel().default_body_model(num_betas=16, dtype=torch.float64)
    rest = bm.rest_joints()[0]
    pose = torch.zeros(3, 52, 3, dtype=torch.float64)
    pose[0, J["left_elbow"], 1] = -np.pi / 2  # -y at the left elbow flexes it: forearm forward (+z)
    pose[1, J["left_knee"], 0] = np.pi / 2  # +x at the knee flexes it: shin backwards (-z)
    pose[2, J["left_shoulder"], 2] = -np.pi / 2  # -z at the left shoulder lowers the arm
    out = bm(pose).joints
    fore = float((rest[J["left_wrist"]] - rest[J["left_elbow"]]).norm())
    np.testing.assert_allclose(out[0, J["left_wrist"]] - out[0, J["left_elbow"]], [0, 0, fore], atol=0.02 * fore)
    shin = float((rest[J["left_ankle"]] - rest[J["left_knee"]]).norm())
    d = out[1, J["left_ankle"]] - out[1, J["left_knee"]]
    assert float(d[2]) < -0.95 * shin and abs(float(d[1])) < 0.1 * shin
    arm = out[2, J["left_wrist"]] - out[2, J["left_shoulder"]]
    assert float(arm[1]) < -0.95 * float(arm.norm())
