"""Tests for empose_core.sensors: sets, sites, frames, virtual sensors, offsets."""
import math

import numpy as np
import pytest
import torch

from empose_core.errors import DataFileError, InputError
from empose_core.rotations import axis_angle_to_matrix, geodesic_angle, matrix_to_axis_angle
from empose_core.sensors import (SENSOR_NAMES, SENSOR_SEGMENT_JOINT, SENSOR_SET_6, SENSOR_SET_12,
                                 SENSOR_TAGS, SMPLH_SITE_VERTEX_IDS, SubjectOffsets, apply_offsets,
                                 auxiliary_vertices, canonical_sensor_name, estimate_subject_offsets,
                                 frame_from_normal_tangent, get_sensor_set, random_subject_offsets,
                                 remove_offsets, sample_translations, sensor_frames_from_mesh)

D = torch.float64


# ------------------------------------------------------------------------------------- sets

def test_reference_order_and_six_sensor_set():
    assert SENSOR_SET_12.names == SENSOR_NAMES and len(SENSOR_NAMES) == 12
    assert SENSOR_NAMES[2] == "right_lower_arm" and SENSOR_NAMES[11] == "left_lower_leg"
    s6 = get_sensor_set("6")
    assert s6 is SENSOR_SET_6 and s6.indices == (0, 1, 2, 6, 7, 11)
    assert s6.names == ("back", "head", "right_lower_arm", "right_lower_leg", "left_lower_arm",
                        "left_lower_leg")
    assert get_sensor_set(12) is SENSOR_SET_12 and get_sensor_set(6) is SENSOR_SET_6
    assert [SMPLH_SITE_VERTEX_IDS[n] for n in SENSOR_NAMES] == \
        [3027, 3748, 5430, 5178, 5006, 4447, 4559, 1961, 1391, 1535, 959, 1072]


def test_aliases_and_custom_sets():
    assert canonical_sensor_name("r_wrist_3") == "right_lower_arm"
    assert canonical_sensor_name("L_LOW_LEG_12") == "left_lower_leg"
    assert canonical_sensor_name("RSH") == "right_shoulder"
    assert canonical_sensor_name("ID120.Set7.Num8") == "back"
    ss = get_sensor_set(["head_1", "back", "l_arm_4"])
    assert ss.names == ("head", "back", "left_upper_arm") and ss.indices == (1, 0, 8)
    assert ss.tags == ("head_1", "back_8", "l_arm_4")
    assert ss.index("l_arm_4") == 2 and "back_8" in ss and "right_lower_leg" not in ss
    assert get_sensor_set("back,head") .names == ("back", "head")
    # the reference tags in order resolve to the 12-set
    assert get_sensor_set(list(SENSOR_TAGS)) is SENSOR_SET_12
    assert SENSOR_SEGMENT_JOINT["right_lower_arm"] == "right_elbow"
    assert SENSOR_SET_6.segment_joints[0] == "spine3"


def test_unknown_sensor_name_errors():
    with pytest.raises(InputError) as e:
        get_sensor_set(["back", "left_elbow_pad"])
    msg = str(e.value)
    assert "left_elbow_pad" in msg and "right_lower_arm" in msg and "back_8" in msg
    with pytest.raises(InputError, match="'7'"):
        get_sensor_set("7")
    with pytest.raises(InputError, match="more than once"):
        get_sensor_set(["back", "back_8"])
    with pytest.raises(InputError, match="empty"):
        get_sensor_set([])
    with pytest.raises(InputError, match="not in sensor set"):
        SENSOR_SET_6.index("right_upper_arm")


# ---------------------------------------------------------------------- aux vertex and frames

def test_auxiliary_vertex_rule_on_hand_made_mesh():
    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 2], [1, 0, 4]])
    # h(v) = first corner != v of the highest-index face containing v
    assert auxiliary_vertices(faces, [2, 0, 4, 1, 3]).tolist() == [3, 1, 1, 0, 4]


def _fan_mesh():
    v = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, 0.2], [-1.0, 0.0, 0.0],
                      [0.0, -1.0, 0.3], [0.3, 0.2, 1.0]], dtype=D)
    f = torch.tensor([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [1, 2, 5]])
    return v, f


def test_frame_on_small_mesh_matches_hand_computation():
    v, f = _fan_mesh()
    vn = v.numpy()
    n = np.zeros(3)
    for a, b, c in [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 1)]:  # the faces containing vertex 0
        n += np.cross(vn[b] - vn[a], vn[c] - vn[a])
    n /= np.linalg.norm(n)
    h = int(auxiliary_vertices(f.numpy(), [0])[0])
    assert h == 4  # face 3 = (0, 4, 1)
    p, r = sensor_frames_from_mesh(v[None], f, [0], [h])
    r = r[0, 0]
    torch.testing.assert_close(p[0, 0], v[0])
    torch.testing.assert_close(r[:, 2], torch.as_tensor(n), atol=1e-12, rtol=0)
    torch.testing.assert_close(r.T @ r, torch.eye(3, dtype=D), atol=1e-12, rtol=0)
    assert abs(float(torch.linalg.det(r)) - 1.0) < 1e-12
    # x is the tangent direction towards h (u minus its normal part)
    u = vn[h] - vn[0]
    u /= np.linalg.norm(u)
    x_want = u - (u @ n) * n
    x_want /= np.linalg.norm(x_want)
    torch.testing.assert_close(r[:, 0], torch.as_tensor(x_want), atol=1e-12, rtol=0)
    torch.testing.assert_close(r[:, 1], torch.as_tensor(np.cross(n, x_want)), atol=1e-12, rtol=0)


def test_frame_degenerate_input_is_finite_and_orthonormal():
    n = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]], dtype=D)
    u = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=D)
    r = frame_from_normal_tangent(n, u)
    assert torch.isfinite(r).all()
    for i in (0, 2):
        torch.testing.assert_close(r[i].T @ r[i], torch.eye(3, dtype=D), atol=1e-12, rtol=0)
        assert float(torch.linalg.det(r[i])) > 0.999
    torch.testing.assert_close(r[0][:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=D))


def test_frames_rotate_with_the_mesh():
    v, f = _fan_mesh()
    g = axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.5], dtype=D))
    _, r = sensor_frames_from_mesh(v[None], f, [0, 2], [4, 3])
    _, r2 = sensor_frames_from_mesh((v @ g.T)[None], f, [0, 2], [4, 3])
    torch.testing.assert_close(r2, g @ r, atol=1e-12, rtol=0)


# ----------------------------------------------------------------------------------- offsets

def test_apply_and_remove_offsets():
    gen = torch.Generator().manual_seed(0)
    p = torch.randn(4, 12, 3, generator=gen, dtype=D)
    rs = axis_angle_to_matrix(torch.randn(4, 12, 3, generator=gen, dtype=D))
    off = random_subject_offsets(3)
    pp, rr = apply_offsets(p, rs, off.means, off.r)
    torch.testing.assert_close(pp[2, 5], p[2, 5] + rs[2, 5] @ off.means[5])
    torch.testing.assert_close(rr[1, 7], rs[1, 7] @ off.r[7])
    t, r = remove_offsets(pp, rr, p, rs)
    torch.testing.assert_close(t, off.means.expand(4, 12, 3), atol=1e-12, rtol=0)
    torch.testing.assert_close(r, off.r.expand(4, 12, 3, 3), atol=1e-12, rtol=0)


def test_offsets_npz_round_trip_exact(tmp_path):
    off = random_subject_offsets(11, subject="0402")
    path = tmp_path / "0402_offsets.npz"
    off.to_npz(path)
    with np.load(path) as z:
        assert sorted(z.files) == ["covs", "means", "r", "vertex_ids"]
        assert z["means"].shape == (12, 3) and z["vertex_ids"].dtype == np.int64
    back = SubjectOffsets.from_npz(path)
    assert back.subject == "0402"
    for k in ("means", "covs", "r", "vertex_ids"):
        assert torch.equal(getattr(back, k), getattr(off, k)), k
    sel = back.select("6")
    assert sel.names == SENSOR_SET_6.names
    assert torch.equal(sel.means[3], off.means[6])


def test_offsets_npz_errors_name_the_file(tmp_path):
    off = random_subject_offsets(1)
    arrs = dict(means=off.means.numpy(), covs=off.covs.numpy(), r=off.r.numpy(),
                vertex_ids=off.vertex_ids.numpy())
    p1 = tmp_path / "a_offsets.npz"
    np.savez(p1, **{k: v for k, v in arrs.items() if k != "covs"})
    with pytest.raises(DataFileError, match=r"a_offsets\.npz.*covs"):
        SubjectOffsets.from_npz(p1)
    p2 = tmp_path / "b_offsets.npz"
    np.savez(p2, **{**arrs, "means": arrs["means"][:6]})
    with pytest.raises(DataFileError, match=r"b_offsets\.npz.*'means'.*\(6, 3\)"):
        SubjectOffsets.from_npz(p2)
    p3 = tmp_path / "c_offsets.npz"
    bad = arrs["r"].copy()
    bad[2, 0, 0] = np.nan
    np.savez(p3, **{**arrs, "r": bad})
    with pytest.raises(DataFileError, match=r"c_offsets\.npz.*NaN"):
        SubjectOffsets.from_npz(p3)
    p4 = tmp_path / "d_offsets.npz"
    np.savez(p4, **{**arrs, "r": arrs["r"] * 2.0})
    with pytest.raises(DataFileError, match="not rotation"):
        SubjectOffsets.from_npz(p4)
    with pytest.raises(DataFileError, match="not found"):
        SubjectOffsets.from_npz(tmp_path / "missing_offsets.npz")
    p5 = tmp_path / "e_offsets.npz"
    p5.write_bytes(b"not a zip")
    with pytest.raises(DataFileError, match=r"e_offsets\.npz"):
        SubjectOffsets.from_npz(p5)


def test_sample_translations_statistics():
    off = random_subject_offsets(5)
    gen = torch.Generator().manual_seed(123)
    n = 40000
    t = sample_translations(off, gen, per="frame", shape=(n,))
    assert t.shape == (n, 12, 3)
    mean = t.mean(0)
    d = t - mean
    cov = torch.einsum("nsi,nsj->sij", d, d) / (n - 1)
    sig = off.covs.diagonal(dim1=-2, dim2=-1).sqrt()  # (12, 3)
    # standard error of the mean: sigma / sqrt(n) < 0.04 mm; of cov entries ~ sigma^2 sqrt(2/n)
    assert ((mean - off.means).abs() / sig).max() < 5.0 / math.sqrt(n)
    scale = off.covs.diagonal(dim1=-2, dim2=-1).max(-1).values[:, None, None]
    assert ((cov - off.covs).abs() / scale).max() < 0.04
    # per sequence: one draw held over the time axis
    ts = sample_translations(off, torch.Generator().manual_seed(1), per="sequence", shape=(3, 5))
    assert ts.shape == (3, 5, 12, 3)
    assert torch.equal(ts[:, 0:1].expand_as(ts), ts) and not torch.equal(ts[0], ts[1])
    # reproducible with the same seed
    ts2 = sample_translations(off, torch.Generator().manual_seed(1), per="sequence", shape=(3, 5))
    assert torch.equal(ts, ts2)
    with pytest.raises(InputError, match="per"):
        sample_translations(off, gen, per="window")


def test_random_subject_offsets_plausible_and_deterministic():
    a, b = random_subject_offsets(7), random_subject_offsets(7)
    assert torch.equal(a.means, b.means) and torch.equal(a.r, b.r)
    assert not torch.equal(a.means, random_subject_offsets(8).means)
    assert ((a.means[:, 2] >= 0.01) & (a.means[:, 2] <= 0.03)).all()
    assert a.means[:, :2].abs().max() <= 0.01
    ang = torch.rad2deg(matrix_to_axis_angle(a.r).norm(dim=-1))
    assert ((ang >= 5 - 1e-6) & (ang <= 15 + 1e-6)).all()
    ev = torch.linalg.eigvalsh(a.covs).sqrt()
    assert ((ev >= 0.003 - 1e-9) & (ev <= 0.008 + 1e-9)).all()
    torch.testing.assert_close(a.r.transpose(-1, -2) @ a.r, torch.eye(3, dtype=D).expand(12, 3, 3))


def test_estimate_subject_offsets_recovers_offsets():
    gen = torch.Generator().manual_seed(4)
    off = random_subject_offsets(2)
    t_frames = 400
    p_site = torch.randn(t_frames, 12, 3, generator=gen, dtype=D)
    r_site = axis_angle_to_matrix(torch.randn(t_frames, 12, 3, generator=gen, dtype=D))
    t = sample_translations(off, gen, per="frame", shape=(t_frames,))
    jitter = axis_angle_to_matrix(0.01 * torch.randn(t_frames, 12, 3, generator=gen, dtype=D))
    p_meas, r_meas = apply_offsets(p_site, r_site, t, off.r @ jitter)
    est = estimate_subject_offsets(p_meas, r_meas, p_site, r_site, subject="x")
    assert (est.means - off.means).abs().max() < 0.002
    assert geodesic_angle(est.r, off.r).max() < math.radians(0.3)
    assert ((est.covs - off.covs).abs().max() / off.covs.abs().max()) < 0.3


# --------------------------------------------------------------------- sites and virtual sensors

from empose_core.bodymodel import BodyModel, load_body_model_file  # noqa: E402
from empose_core.sensors import (DEFAULT_MODEL_SITE_VERTEX_IDS, SITE_RULES, VirtualSensors,  # noqa: E402
                                 dominant_joints, rule_site_vertices, site_table,
                                 virtual_sensors_from_mesh)
from synthetic_models import write_smplh_npz  # noqa: E402


@pytest.fixture(scope="module")
def smplh_data(tmp_path_factory):
    """A synthetic SMPL-H-layout model with the 6890-vertex count (reference site ids apply)."""
    return load_body_model_file(write_smplh_npz(tmp_path_factory.mktemp("bm") / "model.npz"))


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """A synthetic SMPL-H-layout model with 2000 vertices (the per-segment rule applies)."""
    return load_body_model_file(write_smplh_npz(tmp_path_factory.mktemp("bm") / "small.npz",
                                                num_vertices=2000))


def _check_table_topology(table, data):
    faces = np.asarray(data.faces)
    assert list(table.aux_ids) == auxiliary_vertices(faces, table.vertex_ids).tolist()
    for v, h, ring, nb in zip(table.vertex_ids, table.aux_ids, table.ring_faces, table.ring_vertices):
        want = [tuple(f) for f in faces[(faces == v).any(1)].tolist()]
        assert list(ring) == want and len(ring) > 0
        assert h in nb and v not in nb


def test_site_table_reference_ids_on_smplh_topology(smplh_data):
    t = site_table(smplh_data, "12")
    assert t.source == "reference"
    assert list(t.vertex_ids) == [3027, 3748, 5430, 5178, 5006, 4447, 4559, 1961, 1391, 1535, 959, 1072]
    _check_table_topology(t, smplh_data)
    t6 = site_table(smplh_data, "6")
    assert t6.vertex_ids == tuple(t.vertex_ids[i] for i in (0, 1, 2, 6, 7, 11))
    assert t.select("6") == t6
    # overrides
    o = site_table(smplh_data, ["back", "head"], vertex_ids={"head_1": 10, "back": 20})
    assert o.vertex_ids == (20, 10) and o.source == "override"
    with pytest.raises(InputError, match="out of range"):
        site_table(smplh_data, ["back"], vertex_ids=[7000])
    with pytest.raises(InputError, match="3 entries"):
        site_table(smplh_data, "6", vertex_ids=[1, 2, 3])


def test_rule_sites_follow_the_segments(small_data):
    t = site_table(small_data, "12")
    assert t.source == "rule" and len(set(t.vertex_ids)) == 12
    _check_table_topology(t, small_data)
    names = small_data.joint_names
    dom = dominant_joints(small_data.weights)
    v = np.asarray(small_data.v_template)
    j = np.asarray(small_data.J_regressor) @ v
    for s, vid in zip(t.names, t.vertex_ids):
        rule = SITE_RULES[s]
        assert names[dom[vid]] == SENSOR_SEGMENT_JOINT[s] == rule.joint
        c = j[names.index(rule.axis_from)] + rule.fraction * (j[names.index(rule.axis_to)] -
                                                               j[names.index(rule.axis_from)])
        assert (v[vid] - c) @ np.asarray(rule.direction) > 0.01, s  # on the requested side
        if s.startswith("right_"):
            assert v[vid, 0] < 0
        if s.startswith("left_"):
            assert v[vid, 0] > 0
    # deterministic
    assert rule_site_vertices(small_data) == dict(zip(t.names, t.vertex_ids))
    with pytest.raises(InputError, match="6890"):
        site_table(small_data, method="reference")


def test_subset_virtual_sensors_equal_full_mesh(smplh_data):
    bm = BodyModel(smplh_data, num_betas=10, dtype=D)
    vs = VirtualSensors(bm, "12")
    assert len(vs.subset_vertex_ids) < 200
    gen = torch.Generator().manual_seed(0)
    pose = 0.4 * torch.randn(3, 22, 3, generator=gen, dtype=D)
    betas = torch.randn(3, 10, generator=gen, dtype=D)
    trans = torch.randn(3, 3, generator=gen, dtype=D)
    off = random_subject_offsets(0)
    for o in (None, off):
        p, r = vs(pose, betas, trans, offsets=o)
        full = bm(pose, betas, trans).vertices
        pf, rf = virtual_sensors_from_mesh(full, bm.faces, vs.sites, offsets=o)
        assert p.shape == (3, 12, 3) and r.shape == (3, 12, 3, 3)
        torch.testing.assert_close(p, pf, atol=1e-6, rtol=0)
        torch.testing.assert_close(r, rf, atol=1e-6, rtol=0)
        torch.testing.assert_close(r.transpose(-1, -2) @ r, torch.eye(3, dtype=D).expand_as(r),
                                   atol=1e-10, rtol=0)
    # the 6-set is the 12-set's rows; no body-model data in the state_dict
    p6, _ = VirtualSensors(bm, "6")(pose, betas, trans)
    p12, _ = vs(pose, betas, trans)
    torch.testing.assert_close(p6, p12[:, [0, 1, 2, 6, 7, 11]])
    assert len(vs.state_dict()) == 0


def test_root_rotation_rotates_sensor_frames(smplh_data):
    bm = BodyModel(smplh_data, num_betas=10, dtype=D)
    vs = VirtualSensors(bm, "12")
    gen = torch.Generator().manual_seed(1)
    pose = 0.3 * torch.randn(2, 22, 3, generator=gen, dtype=D)
    betas = torch.randn(2, 10, generator=gen, dtype=D)
    pose[:, 0] = 0.0
    p, r = vs(pose, betas)
    g_aa = torch.tensor([[0.2, 1.3, -0.4], [-2.0, 0.1, 0.5]], dtype=D)
    pose2 = pose.clone()
    pose2[:, 0] = g_aa
    p2, r2 = vs(pose2, betas)
    g = axis_angle_to_matrix(g_aa)[:, None]
    j0 = bm.rest_joints(betas)[:, 0][:, None]  # the root turns about the rest pelvis
    torch.testing.assert_close(p2, (g @ (p - j0)[..., None])[..., 0] + j0, atol=1e-10, rtol=0)
    torch.testing.assert_close(r2, g @ r, atol=1e-10, rtol=0)


def test_virtual_sensors_gradients(small_data):
    bm = BodyModel(small_data, num_betas=4, dtype=D)
    vs = VirtualSensors(bm, "6")
    gen = torch.Generator().manual_seed(2)
    pose = (0.3 * torch.randn(1, 22, 3, generator=gen, dtype=D)).requires_grad_(True)
    betas = torch.randn(1, 4, generator=gen, dtype=D).requires_grad_(True)
    t = torch.full((6, 3), 0.02, dtype=D, requires_grad=True)
    r = torch.eye(3, dtype=D).expand(6, 3, 3)

    def f(pose_, betas_, t_):
        p, rr = vs(pose_, betas_, offsets=(t_, r))
        return torch.cat([p.flatten(), rr.flatten()])

    assert torch.autograd.gradcheck(f, (pose, betas, t), eps=1e-6, atol=1e-5)


def test_measurements_for_sequences(smplh_data):
    bm = BodyModel(smplh_data, num_betas=10, dtype=D)
    vs = VirtualSensors(bm, "6")
    gen = torch.Generator().manual_seed(3)
    b, t = 2, 4
    pose = 0.3 * torch.randn(b, t, 22, 3, generator=gen, dtype=D)
    betas = torch.randn(b, 10, generator=gen, dtype=D)
    trans = torch.randn(b, t, 3, generator=gen, dtype=D)
    off = random_subject_offsets(4)
    tr = sample_translations(off.select("6"), torch.Generator().manual_seed(0), "sequence", (b, t))
    meas = vs.measurements(pose, betas, trans, offsets=(tr, off.select("6").r))
    assert meas.positions.shape == (b, t, 6, 3) and meas.names == SENSOR_SET_6.names
    assert meas.mask.all() and meas.mask.shape == (b, t, 6)
    for i in range(b):
        p, r = vs(pose[i], betas[i], trans[i], offsets=(tr[i], off.select("6").r))
        torch.testing.assert_close(meas.positions[i], p)
        torch.testing.assert_close(meas.rotations[i], r)
    with pytest.raises(InputError, match="trans"):
        vs.measurements(pose, betas, trans[:, :2])


def test_default_model_sites():
    from empose_core.bodymodel import DEFAULT_BODY_MODEL_PATH, load_default_body_model_data

    assert DEFAULT_BODY_MODEL_PATH.is_file(), "the shipped default body model is missing"
    data = load_default_body_model_data()
    t = site_table(data, "12")
    assert t.source == "default", "the shipped default's sha256 is not the one the site table was made for"
    # the rule still reproduces the hard-coded ids
    assert rule_site_vertices(data) == DEFAULT_MODEL_SITE_VERTEX_IDS
    assert t.vertex_ids == tuple(DEFAULT_MODEL_SITE_VERTEX_IDS[n] for n in SENSOR_NAMES)
    dom = dominant_joints(data.weights)
    for s, vid in zip(t.names, t.vertex_ids):
        assert data.joint_names[dom[vid]] == SENSOR_SEGMENT_JOINT[s], s
    _check_table_topology(t, data)


def test_default_model_virtual_sensors_face_outwards():
    from empose_core.bodymodel import DEFAULT_BODY_MODEL_PATH, default_body_model

    assert DEFAULT_BODY_MODEL_PATH.is_file(), "the shipped default body model is missing"
    bm = default_body_model(num_betas=10, dtype=D)
    vs = VirtualSensors(bm, "12")
    rest = torch.zeros(1, 22, 3, dtype=D)
    _, r = vs(rest)
    for i, s in enumerate(vs.names):  # the rest normal points along the rule's direction
        assert float(r[0, i, :, 2] @ torch.tensor(SITE_RULES[s].direction, dtype=D)) > 0.8, s
    gen = torch.Generator().manual_seed(5)
    pose = 0.4 * torch.randn(2, 22, 3, generator=gen, dtype=D)
    betas = torch.randn(2, 10, generator=gen, dtype=D)
    p, r = vs(pose, betas)
    pf, rf = virtual_sensors_from_mesh(bm(pose, betas).vertices, bm.faces, vs.sites)
    torch.testing.assert_close(p, pf, atol=1e-6, rtol=0)
    torch.testing.assert_close(r, rf, atol=1e-6, rtol=0)
