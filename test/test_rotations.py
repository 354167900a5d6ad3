import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from empose_core import geometry as G
from empose_core import rotations as R



@pytest.fixture(autouse=True, scope="module")
def _float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def random_rotations(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return R.quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


def scipy_matrix(aa):
    from scipy.spatial.transform import Rotation
    return torch.from_numpy(Rotation.from_rotvec(aa.numpy()).as_matrix())


vec3 = st.lists(st.floats(-4.0, 4.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_axis_angle_matrix_matches_scipy(v):
    aa = torch.tensor([v], dtype=torch.float64)
    assert torch.allclose(R.axis_angle_to_matrix(aa), scipy_matrix(aa), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_round_trip_axis_angle(v):
    aa = torch.tensor([v], dtype=torch.float64)
    m = R.axis_angle_to_matrix(aa)
    back = R.matrix_to_axis_angle(m)
    assert back.norm() <= math.pi + 1e-9
    assert torch.allclose(R.axis_angle_to_matrix(back), m, atol=1e-10)
    q = R.axis_angle_to_quaternion(aa)
    assert torch.allclose(R.quaternion_to_matrix(q), m, atol=1e-12)
    assert torch.allclose(R.quaternion_to_matrix(R.matrix_to_quaternion(m)), m, atol=1e-10)


def test_quaternion_order_is_xyzw():
    q = R.axis_angle_to_quaternion(torch.tensor([0.0, 0.0, math.pi / 2]))
    s = math.sqrt(0.5)
    assert torch.allclose(q, torch.tensor([0.0, 0.0, s, s]), atol=1e-12)
    m = R.quaternion_to_matrix(q)
    assert torch.allclose(m @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-12)


def test_near_zero_and_near_pi():
    for ang in [0.0, 1e-9, 1e-5, 1e-3, math.pi - 1e-7, math.pi, math.pi - 1e-3]:
        for axis in [torch.tensor([1.0, 0, 0]), torch.tensor([0.3, -0.5, 0.81]) / 1.0]:
            axis = axis / axis.norm()
            aa = axis * ang
            m = R.axis_angle_to_matrix(aa)
            assert torch.allclose(m, scipy_matrix(aa[None])[0], atol=1e-12)
            back = R.matrix_to_axis_angle(m)
            assert torch.allclose(R.axis_angle_to_matrix(back), m, atol=1e-9)
            assert abs(float(back.norm()) - ang) < 1e-6
            assert abs(float(R.geodesic_angle(torch.eye(3), m)) - ang) < 1e-7


def test_gradients_finite_at_zero():
    aa = torch.zeros(3, requires_grad=True)
    R.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    m = torch.eye(3, requires_grad=True)
    R.matrix_to_axis_angle(m).sum().backward()
    assert torch.isfinite(m.grad).all()
    aa2 = torch.tensor([1e-8, 0.0, 0.0], requires_grad=True)
    torch.autograd.gradcheck(R.axis_angle_to_matrix, (aa2,))
    aa3 = torch.tensor([0.3, -1.1, 0.4], requires_grad=True)
    torch.autograd.gradcheck(R.axis_angle_to_matrix, (aa3,))


def test_quaternion_multiply_matches_matrices():
    g = torch.Generator().manual_seed(1)
    q1 = torch.randn(50, 4, generator=g)
    q2 = torch.randn(50, 4, generator=g)
    q1, q2 = R.quaternion_normalize(q1), R.quaternion_normalize(q2)
    lhs = R.quaternion_to_matrix(R.quaternion_multiply(q1, q2))
    assert torch.allclose(lhs, R.quaternion_to_matrix(q1) @ R.quaternion_to_matrix(q2), atol=1e-12)
    ident = R.quaternion_multiply(q1, R.quaternion_conjugate(q1))
    assert torch.allclose(ident, torch.tensor([0.0, 0, 0, 1]).expand(50, 4), atol=1e-12)


def test_slerp_constant_speed_and_endpoints():
    q0 = R.axis_angle_to_quaternion(torch.tensor([0.0, 0.0, 0.0]))
    q1 = R.axis_angle_to_quaternion(torch.tensor([0.0, 2.0, 0.0]))
    for t in [0.0, 0.25, 0.5, 1.0]:
        q = R.quaternion_slerp(q0, q1, t)
        assert torch.allclose(R.quaternion_to_axis_angle(q), torch.tensor([0.0, 2.0 * t, 0.0]), atol=1e-10)
    # shorter arc: -q1 is the same rotation
    q = R.quaternion_slerp(q0, -q1, 0.5)
    assert torch.allclose(R.quaternion_to_matrix(q), R.axis_angle_to_matrix(torch.tensor([0.0, 1.0, 0.0])), atol=1e-10)


def test_sign_continuity():
    aa = torch.linspace(0, 6 * math.pi, 200)[:, None] * torch.tensor([0.0, 0.0, 1.0])
    q = R.axis_angle_to_quaternion(aa)
    q = torch.where(torch.arange(200)[:, None] % 3 == 0, -q, q)  # scramble signs
    c = R.quaternion_sign_continuity(q, dim=-2)
    assert ((c[1:] * c[:-1]).sum(-1) >= 0).all()
    assert torch.allclose(R.quaternion_to_matrix(c), R.quaternion_to_matrix(q), atol=1e-12)
    multi = torch.stack([q, q], dim=1)  # (T, J, 4): time axis -3
    c2 = R.quaternion_sign_continuity(multi, dim=-3)
    assert torch.allclose(c2[:, 0], c)


def test_rot6d_round_trip_and_gram_schmidt():
    m = random_rotations(100)
    assert torch.allclose(R.rot6d_to_matrix(R.matrix_to_rot6d(m)), m, atol=1e-12)
    noisy = R.matrix_to_rot6d(m) * 3.0 + 0.01
    out = R.rot6d_to_matrix(noisy)
    assert torch.allclose(out.transpose(-1, -2) @ out, torch.eye(3).expand(100, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(out), torch.ones(100), atol=1e-12)


def test_geodesic_angle_properties():
    a, b = random_rotations(200, 2), random_rotations(200, 3)
    g = random_rotations(200, 4)
    d = R.geodesic_angle(a, b)
    assert ((d >= 0) & (d <= math.pi + 1e-12)).all()
    assert torch.allclose(d, R.geodesic_angle(b, a), atol=1e-9)
    assert torch.allclose(d, R.geodesic_angle(g @ a, g @ b), atol=1e-9)  # left invariance
    assert torch.allclose(d, R.geodesic_angle(a @ g, b @ g), atol=1e-9)  # right invariance
    ref = torch.arccos(((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2)
    assert torch.allclose(d, ref, atol=1e-6)
    qa, qb = R.matrix_to_quaternion(a), R.matrix_to_quaternion(b)
    assert torch.allclose(R.quaternion_angle(qa, -qb), d, atol=1e-9)


def test_euler_and_axis_rotation():
    ang = torch.tensor([0.3, -0.2, 1.1])
    m = R.euler_to_matrix(ang, "XYZ")
    expect = R.rotation_about_axis("x", 0.3) @ R.rotation_about_axis("y", -0.2) @ R.rotation_about_axis("z", 1.1)
    assert torch.allclose(m, expect, atol=1e-12)
    from scipy.spatial.transform import Rotation
    assert np.allclose(m.numpy(), Rotation.from_euler("XYZ", ang.numpy()).as_matrix(), atol=1e-12)
    with pytest.raises(ValueError):
        R.euler_to_matrix(ang, "XXY")
    z = R.rotation_about_axis(torch.tensor([0.0, 0.0, 2.0]), torch.tensor(math.pi / 2))
    assert torch.allclose(z @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1.0, 0]), atol=1e-12)


def test_rotation_average_recovers_rotation_with_det_fix():
    g = torch.Generator().manual_seed(5)
    true = random_rotations(1, 9)[0]
    noise = R.axis_angle_to_matrix(0.05 * torch.randn(500, 3, generator=g))
    est = G.rotation_average(true @ noise)
    assert float(R.geodesic_angle(est, true)) < math.radians(0.5)
    # Without the det fix the SVD projection of this sum would be a reflection.
    refl = torch.diag(torch.tensor([1.0, 1.0, -1.0]))
    m = G.nearest_rotation(refl)
    assert abs(float(torch.linalg.det(m)) - 1.0) < 1e-12
    w = torch.zeros(500)
    w[:3] = 1
    assert torch.allclose(G.rotation_average(true @ noise, w), G.rotation_average((true @ noise)[:3]), atol=1e-12)


def test_procrustes_recovers_similarity():
    g = torch.Generator().manual_seed(7)
    x = torch.randn(8, 22, 3, generator=g)
    rot = random_rotations(8, 11)
    s = torch.rand(8, generator=g) + 0.5
    t = torch.randn(8, 3, generator=g)
    y = s[:, None, None] * (x @ rot.transpose(-1, -2)) + t[:, None]
    s_hat, r_hat, t_hat = G.procrustes(x, y)
    assert torch.allclose(s_hat, s, atol=1e-10)
    assert torch.allclose(r_hat, rot, atol=1e-10)
    assert torch.allclose(t_hat, t, atol=1e-10)
    assert torch.allclose(G.procrustes_align(x, y), y, atol=1e-10)
    # rigid: scale stays 1
    s1, r1, _ = G.procrustes(x, y, scale=False)
    assert torch.allclose(s1, torch.ones(8))
    assert torch.allclose(r1, rot, atol=1e-10)


def test_procrustes_never_reflects():
    x = torch.randn(30, 3, generator=torch.Generator().manual_seed(3))
    y = x * torch.tensor([1.0, 1.0, -1.0])  # a mirror image
    _, r, _ = G.procrustes(x, y)
    assert abs(float(torch.linalg.det(r)) - 1.0) < 1e-10
