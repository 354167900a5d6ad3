"""Skinning (BodyModel, VertexSubset) on synthetic SMPL-H-layout models; numpy/scipy oracles."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from synthetic_models import rest_joints, write_smplh_npz

from empose_core.bodymodel import (SMPLH_JOINT_NAMES, SMPLH_PARENTS, BodyModel, default_body_model,
                                   load_body_model_file, load_default_body_model_data)
from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix

F64 = torch.float64


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """SMPL-H-sized: 6890 vertices, 52 joints, 16 betas, nonzero posedirs."""
    return load_body_model_file(write_smplh_npz(tmp_path_factory.mktemp("bm") / "model.npz"))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return load_body_model_file(write_smplh_npz(tmp_path_factory.mktemp("bm") / "tiny.npz", num_vertices=300))


@pytest.fixture(scope="module")
def bm64(data):
    return BodyModel(data, num_betas=16, dtype=F64)


def _inputs(b, j=52, k=16, seed=0, scale=0.4):
    g = torch.Generator().manual_seed(seed)
    return (scale * torch.randn(b, j, 3, generator=g, dtype=F64), torch.randn(b, k, generator=g, dtype=F64),
            0.5 * torch.randn(b, 3, generator=g, dtype=F64))


def test_zero_pose_gives_the_template(bm64, data):
    out = bm64(torch.zeros(2, 52, 3, dtype=F64))
    np.testing.assert_allclose(out.joints[1].numpy(), data.J_regressor @ data.v_template, atol=1e-12)
    np.testing.assert_allclose(out.vertices[0].numpy(), data.v_template, atol=1e-12)
    assert torch.equal(out.joint_rotations, torch.eye(3, dtype=F64).expand(2, 52, 3, 3))
    # ... and for a shape: the joints of the shaped template
    _, betas, _ = _inputs(1)
    v_shaped = data.v_template + data.shapedirs @ betas[0].numpy()
    out = bm64(torch.zeros(1, 66, dtype=F64), betas)
    np.testing.assert_allclose(out.vertices[0].numpy(), v_shaped, atol=1e-12)
    np.testing.assert_allclose(out.joints[0].numpy(), data.J_regressor @ v_shaped, atol=1e-12)
    np.testing.assert_allclose(bm64.rest_joints(betas)[0].numpy(), data.J_regressor @ v_shaped, atol=1e-12)
    # the synthetic skeleton is what the joint regressor gives
    np.testing.assert_allclose(bm64.rest_joints()[0].numpy(), rest_joints("smplh"), atol=1e-12)


def test_root_rotation_turns_every_vertex_about_the_pelvis(bm64):
    pose, betas, trans = _inputs(3)
    root = torch.zeros(3, 1, 3, dtype=F64)
    root[:, 0] = pose[:, 0]
    out = bm64(root, betas, trans)
    rest = bm64(torch.zeros(3, 1, 3, dtype=F64), betas)
    j0 = bm64.rest_joints(betas)[:, :1]  # (B, 1, 3)
    r = torch.as_tensor(Rotation.from_rotvec(pose[:, 0].numpy()).as_matrix())
    want = torch.einsum("bij,bnj->bni", r, rest.vertices - j0) + j0 + trans[:, None]
    torch.testing.assert_close(out.vertices, want, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.joints[:, 0], j0[:, 0] + trans, rtol=0, atol=1e-12)
    torch.testing.assert_close(out.joint_rotations, r[:, None].expand(3, 52, 3, 3), rtol=0, atol=1e-12)


def test_knee_flexion_is_plus_x_and_moves_the_ankle_back(bm64):
    names = list(SMPLH_JOINT_NAMES)
    pose = torch.zeros(1, 22, 3, dtype=F64)
    pose[0, names.index("left_knee"), 0] = 1.2  # +x = flexion
    out = bm64.forward_joints(pose)
    rest = bm64.rest_joints()[0]
    ank, knee = names.index("left_ankle"), names.index("left_knee")
    moved = out.joints[0, ank] - rest[ank]
    assert moved[2] < -0.3 and moved[1] > 0.1  # backwards and up: the shin swings behind the thigh
    assert torch.allclose(out.joints[0, knee], rest[knee])
    shin = (rest[ank] - rest[knee]).norm()
    assert torch.isclose((out.joints[0, ank] - out.joints[0, knee]).norm(), shin)  # rigid bone


def _numpy_lbs(data, pose, betas, trans):
    """Independent per-vertex LBS with 4x4 matrices and scipy rotations (slow, tiny models only)."""
    nj, nv = data.num_joints, data.num_vertices
    rots = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix()
    rots = np.concatenate([rots, np.tile(np.eye(3), (nj - len(rots), 1, 1))])
    v_shaped = data.v_template + np.einsum("vck,k->vc", data.shapedirs[:, :, :len(betas)], betas)
    jnt = data.J_regressor @ v_shaped
    feat = np.concatenate([(rots[j] - np.eye(3)).ravel() for j in range(1, nj)])
    v_posed = v_shaped + np.einsum("vcp,p->vc", data.posedirs, feat)
    glob = []
    for j in range(nj):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        p = data.parents[j]
        local[:3, 3] = jnt[j] - (jnt[p] if p >= 0 else 0)
        glob.append(local if p < 0 else glob[p] @ local)
    skin = []
    for j in range(nj):
        undo = np.eye(4)
        undo[:3, 3] = -jnt[j]
        skin.append(glob[j] @ undo)
    verts = np.zeros((nv, 3))
    for i in range(nv):
        m = sum(data.weights[i, j] * skin[j] for j in range(nj))
        verts[i] = (m @ np.append(v_posed[i], 1.0))[:3]
    joints = np.stack([g[:3, 3] for g in glob])
    return verts + trans, joints + trans, np.stack([g[:3, :3] for g in glob])


def test_matches_a_per_vertex_numpy_implementation(tiny):
    bm = BodyModel(tiny, num_betas=16, dtype=F64)
    for j_in, k in ((52, 16), (22, 7)):
        pose, betas, trans = _inputs(2, j_in, k, seed=j_in)
        out = bm(pose, betas, trans)
        for i in range(2):
            v, jt, rot = _numpy_lbs(tiny, pose[i].numpy(), betas[i].numpy(), trans[i].numpy())
            np.testing.assert_allclose(out.vertices[i].numpy(), v, rtol=0, atol=1e-12)
            np.testing.assert_allclose(out.joints[i].numpy(), jt, rtol=0, atol=1e-12)
            np.testing.assert_allclose(out.joint_rotations[i].numpy(), rot, rtol=0, atol=1e-12)


def test_subset_equals_the_rows_of_the_full_mesh(bm64):
    pose, betas, trans = _inputs(4, seed=3)
    assert bm64.has_posedirs
    full = bm64(pose, betas, trans)
    ids = [6889, 0, 3027, 1234, 3027, 5000]  # any order, repeats allowed
    sub = bm64.vertex_subset(ids)
    out = sub(pose, betas, trans)
    assert out.vertices.shape == (4, 6, 3) and len(sub) == 6
    torch.testing.assert_close(out.vertices, full.vertices[:, ids], rtol=0, atol=1e-6)
    torch.testing.assert_close(out.joints, full.joints, rtol=0, atol=1e-12)
    # also with partial poses (posedirs cut to the given joints) and fewer betas
    p22 = pose[:, :22]
    torch.testing.assert_close(sub(p22, betas[:, :5]).vertices, bm64(p22, betas[:, :5]).vertices[:, ids],
                               rtol=0, atol=1e-6)
    assert bm64.vertex_subset(np.array(ids)) is sub  # cached
    with pytest.raises(InputError, match="vertex_ids"):
        bm64.vertex_subset([0, 6890])
    with pytest.raises(InputError, match="vertex_ids"):
        bm64.vertex_subset([[1, 2]])


def test_joints_only_equals_the_full_forward(bm64):
    pose, betas, trans = _inputs(3, seed=5)
    full = bm64(pose, betas, trans)
    fj = bm64.forward_joints(pose, betas, trans)
    assert fj.vertices is None
    torch.testing.assert_close(fj.joints, full.joints, rtol=0, atol=1e-12)
    torch.testing.assert_close(fj.joint_rotations, full.joint_rotations, rtol=0, atol=1e-12)


def test_pose_layouts_and_missing_joints(bm64):
    pose, betas, trans = _inputs(2, seed=7)
    p22 = pose[:, :22]
    padded = torch.cat([p22, torch.zeros(2, 30, 3, dtype=F64)], dim=1)
    ref = bm64(padded, betas, trans)
    for p in (p22, p22.reshape(2, 66), axis_angle_to_matrix(p22)):
        out = bm64(p, betas, trans)
        torch.testing.assert_close(out.vertices, ref.vertices, rtol=0, atol=1e-12)
        torch.testing.assert_close(out.joints, ref.joints, rtol=0, atol=1e-12)
    # fewer betas are zero-padded; (K,) and (1, K) broadcast over the batch
    b5 = torch.cat([betas[:1, :5], torch.zeros(1, 11, dtype=F64)], dim=1).expand(2, 16)
    torch.testing.assert_close(bm64(p22, betas[0, :5]).vertices, bm64(p22, b5).vertices, rtol=0, atol=1e-12)
    torch.testing.assert_close(bm64(p22, None, trans[0]).joints, bm64(p22, torch.zeros(2, 16, dtype=F64),
                                                                  trans[:1].expand(2, 3)).joints)


def test_float32_and_float64_agree(data, bm64):
    pose, betas, trans = _inputs(3, seed=11)
    bm32 = BodyModel(data, num_betas=16, dtype=torch.float32)
    out32 = bm32(pose.float(), betas.float(), trans.float())
    out64 = bm64(pose, betas, trans)
    assert out32.vertices.dtype == torch.float32
    torch.testing.assert_close(out32.vertices.double(), out64.vertices, rtol=0, atol=1e-5)
    torch.testing.assert_close(out32.joints.double(), out64.joints, rtol=0, atol=1e-5)
    # a float64 input to a float32 model is cast, not rejected
    assert bm32(pose).vertices.dtype == torch.float32


def test_gradcheck_pose_betas_trans(tiny):
    bm = BodyModel(tiny, num_betas=16, dtype=F64)
    pose, betas, trans = _inputs(2, 22, 16, seed=13)
    pose.requires_grad_(True), betas.requires_grad_(True), trans.requires_grad_(True)
    args = (pose[:1], betas[:1], trans[:1])
    ids = list(range(0, 300, 15))  # 20 vertices on many segments
    sub = bm.vertex_subset(ids)
    assert torch.autograd.gradcheck(lambda p, b, t: sub(p, b, t).vertices, args)
    assert torch.autograd.gradcheck(lambda p, b, t: bm.forward_joints(p, b, t).joints, args)
    # whole mesh, batch of 2: fast mode (random projections of the Jacobian)
    assert torch.autograd.gradcheck(lambda p, b, t: bm(p, b, t).vertices, (pose, betas, trans), fast_mode=True)


def test_num_betas_selection_and_all_betas_kept(data):
    assert data.num_betas == 16
    bm10 = BodyModel(data)  # EM-POSE default: 10
    bm16 = BodyModel(data, num_betas=None)
    assert bm10.num_betas == 10 and bm16.num_betas == 16 and bm10.shapedirs.shape == (10, 6890 * 3)
    pose, betas, _ = _inputs(1, seed=17)
    b10 = betas.float()[:, :10]
    torch.testing.assert_close(bm10(pose.float(), b10).vertices, bm16(pose.float(), b10).vertices)
    with pytest.raises(InputError, match=r"betas: 16 shape values .*num_betas=10"):
        bm10(pose.float(), betas)
    with pytest.raises(InputError, match=r"num_betas=17.* only 16"):
        BodyModel(data, num_betas=17)
    with pytest.raises(InputError, match="dtype"):
        BodyModel(data, dtype=torch.float16)


@pytest.mark.parametrize("kwargs, match", [
    (dict(pose=torch.full((1, 22, 3), float("nan"))), "pose: contains NaN"),
    (dict(pose=torch.zeros(1, 65)), r"pose: shape \(1, 65\)"),
    (dict(pose=torch.zeros(1, 53, 3)), "pose: 53 joints given"),
    (dict(pose=torch.zeros(2, 22, 2)), r"pose: shape \(2, 22, 2\)"),
    (dict(pose=torch.zeros(1, 22, 3), betas=torch.tensor([[0.0, float("inf")]])), "betas: contains NaN or inf"),
    (dict(pose=torch.zeros(2, 22, 3), betas=torch.zeros(3, 4)), r"betas: shape \(3, 4\)"),
    (dict(pose=torch.zeros(1, 22, 3), betas=torch.zeros(1, 11)), "betas: 11 shape values"),
    (dict(pose=torch.zeros(1, 22, 3), trans=torch.tensor([0.0, float("nan"), 0.0])), "trans: contains NaN"),
    (dict(pose=torch.zeros(2, 22, 3), trans=torch.zeros(2, 2)), r"trans: shape \(2, 2\)"),
])
def test_bad_inputs_name_the_argument(data, kwargs, match):
    bm = BodyModel(data)
    with pytest.raises(InputError, match=match):
        bm(**kwargs)
    with pytest.raises(InputError, match=match):
        bm.forward_joints(**kwargs)


def test_module_has_buffers_only_and_moves_with_dtype(tiny):
    bm = BodyModel(tiny, num_betas=4)
    assert list(bm.parameters()) == [] and bm.state_dict() == {}  # the model never enters checkpoints
    assert bm.parents.tolist() == list(SMPLH_PARENTS) and bm.parents[0] == -1
    assert bm.faces.dtype == torch.long and bm.faces.shape == tiny.faces.shape
    assert (bm.num_joints, bm.num_vertices, bm.joint_names) == (52, 300, SMPLH_JOINT_NAMES)
    sub = bm.vertex_subset([1, 2])
    pose, betas, trans = _inputs(2, 52, 4, seed=19)
    want = BodyModel(tiny, num_betas=4, dtype=F64)
    bm.double()
    assert bm.dtype == F64 and bm.vertex_subset([1, 2]) is sub
    out = sub(pose, betas, trans).vertices  # the cached slices follow the cast (float32 values in float64)
    assert out.dtype == F64 and sub.weights.dtype == F64
    torch.testing.assert_close(out, want(pose, betas, trans).vertices[:, [1, 2]], rtol=0, atol=1e-6)


def test_zero_posedirs_are_skipped(tmp_path):
    data = load_body_model_file(write_smplh_npz(tmp_path / "flat.npz", num_vertices=300, posedirs=False))
    bm = BodyModel(data, dtype=F64)
    assert not data.has_posedirs and bm.posedirs.shape == (0, 900)
    assert data.posedirs.shape == (300, 3, 459) and not data.posedirs.any()
    pose = _inputs(1, seed=23)[0]
    v, j, _ = _numpy_lbs(data, pose[0].numpy(), np.zeros(10), np.zeros(3))
    np.testing.assert_allclose(bm(pose).vertices[0].numpy(), v, rtol=0, atol=1e-12)


def test_default_body_model():
    data = load_default_body_model_data()
    assert (data.model_type, data.num_joints, data.num_betas) == ("smplh", 52, 16)
    assert data.joint_names == SMPLH_JOINT_NAMES and data.parents[0] == -1 and not data.has_posedirs
    bm = default_body_model(num_betas=10)
    assert bm is default_body_model(num_betas=10) and bm.num_betas == 10 and bm.posedirs.numel() == 0
    out = bm(torch.zeros(1, 22, 3))
    height = out.vertices[0, :, 1].max() - out.vertices[0, :, 1].min()
    assert 1.4 < float(height) < 2.1  # an adult in metres, y up
    torch.testing.assert_close(out.joints[0], torch.as_tensor(data.J_regressor @ data.v_template).float())
