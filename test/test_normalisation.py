"""Tests for empose_core.sensors.normalisation (paper and deploy modes)."""
import math

import pytest
import torch

from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix, rotation_about_axis
from empose_core.sensors.normalisation import BACK_REST_FRAME, HEADING_BLEND, heading_terms
from empose_core.sensors import (SENSOR_NAMES, DeployNormaliser, SensorMeasurements,
                                 deploy_denormalise_targets, deploy_frame, deploy_normalise,
                                 deploy_normalise_targets, heading_from_rotation,
                                 normalise_measurements, paper_normalise_sensors, paper_normalise_smpl)

D = torch.float64


def _random_rotations(gen, shape):
    aa = torch.randn(shape + (3,), generator=gen, dtype=D) * 1.2
    return axis_angle_to_matrix(aa)


def _stream(gen, b=2, t=7, s=12):
    p = torch.randn(b, t, s, 3, generator=gen, dtype=D)
    r = _random_rotations(gen, (b, t, s))
    m = torch.rand(b, t, s, generator=gen) > 0.2
    m[..., 0] = True
    return p, r, m


# ------------------------------------------------------------------------------------- paper

def test_paper_matches_hand_computation():
    gen = torch.Generator().manual_seed(1)
    p, r, m = _stream(gen, b=1, t=4, s=3)
    root = torch.randn(1, 4, 3, generator=gen, dtype=D)
    trans = torch.randn(1, 4, 3, generator=gen, dtype=D)
    pn, rn, mn = paper_normalise_sensors(p, r, m, root, trans)
    r0 = axis_angle_to_matrix(root[0, 0])
    for t in range(4):
        for s in range(3):
            if m[0, t, s]:
                want_p = r0.T @ (p[0, t, s] - trans[0, t])
                want_r = r0.T @ r[0, t, s]
                torch.testing.assert_close(pn[0, t, s], want_p, rtol=0, atol=1e-12)
                torch.testing.assert_close(rn[0, t, s], want_r, rtol=0, atol=1e-12)
            else:
                assert torch.all(pn[0, t, s] == 0) and torch.all(rn[0, t, s] == 0)
    assert torch.equal(mn, m)


def test_paper_pelvis_aware_hand_computation_and_bias():
    gen = torch.Generator().manual_seed(2)
    p, r, m = _stream(gen, b=1, t=3, s=2)
    root = torch.randn(1, 3, 3, generator=gen, dtype=D)
    trans = torch.randn(1, 3, 3, generator=gen, dtype=D)
    j0 = torch.tensor([[0.01, -0.22, 0.03]], dtype=D)
    pa, _, _ = paper_normalise_sensors(p, r, m, root, trans, pelvis_aware=True, rest_pelvis=j0)
    pr, _, _ = paper_normalise_sensors(p, r, m, root, trans)
    r0 = axis_angle_to_matrix(root[0, 0])
    want = r0.T @ (p[0, 1, 0] - trans[0, 1] - j0[0]) + j0[0]
    torch.testing.assert_close(pa[0, 1, 0], want, rtol=0, atol=1e-12)
    # the two differ by the constant bias (I - R0^T) J0 on every valid reading
    bias = j0[0] - r0.T @ j0[0]
    diff = (pa - pr)[m]
    torch.testing.assert_close(diff, bias.expand_as(diff), rtol=0, atol=1e-12)


def test_paper_pelvis_aware_equals_normalised_smpl_body():
    """A vertex of a body rotated about J0: pelvis-aware normalisation gives the normalised body."""
    gen = torch.Generator().manual_seed(3)
    j0 = torch.tensor([0.0, -0.23, 0.02], dtype=D)
    v_rest = torch.randn(5, 3, generator=gen, dtype=D)  # (posed-in-root-frame) vertices
    root = torch.randn(4, 3, generator=gen, dtype=D)
    trans = torch.randn(4, 3, generator=gen, dtype=D)
    rr = axis_angle_to_matrix(root)
    v = ((rr[:, None] @ (v_rest - j0)[None, :, :, None])[..., 0] + j0 + trans[:, None])  # (T, 5, 3)
    rot = torch.eye(3, dtype=D).expand(4, 5, 3, 3)
    m = torch.ones(4, 5, dtype=torch.bool)
    pn, _, _ = paper_normalise_sensors(v, rot, m, root, trans, pelvis_aware=True, rest_pelvis=j0)
    root_n, trans_n = paper_normalise_smpl(root, trans)
    rn = axis_angle_to_matrix(root_n)
    v_body_n = (rn[:, None] @ (v_rest - j0)[None, :, :, None])[..., 0] + j0 + trans_n[:, None]
    torch.testing.assert_close(pn, v_body_n, rtol=0, atol=1e-12)


def test_paper_smpl_side():
    root = torch.tensor([[0.3, -1.0, 0.2], [0.1, 2.5, -0.4], [0.0, 0.0, 0.0]], dtype=D)
    trans = torch.randn(3, 3, dtype=D)
    root_n, trans_n = paper_normalise_smpl(root, trans)
    assert torch.all(trans_n == 0)
    torch.testing.assert_close(root_n[0], torch.zeros(3, dtype=D), atol=1e-7, rtol=0)
    r0 = axis_angle_to_matrix(root[0])
    for t in range(3):
        torch.testing.assert_close(axis_angle_to_matrix(root_n[t]), r0.T @ axis_angle_to_matrix(root[t]),
                                   atol=1e-12, rtol=0)
    assert torch.all(root_n.norm(dim=-1) <= math.pi + 1e-9)


def test_paper_rejects_nan_and_bad_shapes():
    p = torch.zeros(1, 2, 3, 3, dtype=D)
    r = torch.eye(3, dtype=D).expand(1, 2, 3, 3, 3).clone()
    m = torch.ones(1, 2, 3, dtype=torch.bool)
    root, trans = torch.zeros(1, 2, 3, dtype=D), torch.zeros(1, 2, 3, dtype=D)
    p[0, 1, 2, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        paper_normalise_sensors(p, r, m, root, trans)
    m2 = m.clone()
    m2[0, 1, 2] = False  # NaN under a False mask is fine and comes back zero
    pn, _, _ = paper_normalise_sensors(p, r, m2, root, trans)
    assert torch.all(pn[0, 1, 2] == 0) and torch.isfinite(pn).all()
    with pytest.raises(InputError, match="trans"):
        paper_normalise_sensors(p, r, m2, root, trans[:, :1])
    with pytest.raises(InputError, match="rest_pelvis"):
        paper_normalise_sensors(p, r, m2, root, trans, pelvis_aware=True)


# ------------------------------------------------------------------------------------ deploy

def test_heading_points_forward():
    # back sensor normal pointing out of the back (-z) for a subject facing +z: heading = identity
    r = torch.eye(3, dtype=D)
    r[:, 2] = torch.tensor([0.0, 0.0, -1.0], dtype=D)
    r[:, 0] = torch.tensor([-1.0, 0.0, 0.0], dtype=D)
    h, ok = heading_from_rotation(r)
    assert bool(ok)
    torch.testing.assert_close(h, torch.eye(3, dtype=D))
    # subject turned by +90 deg about +y: faces +x
    g = rotation_about_axis("y", torch.tensor(math.pi / 2, dtype=D))
    h2, _ = heading_from_rotation(g @ r)
    torch.testing.assert_close(h2, g, atol=1e-12, rtol=0)
    torch.testing.assert_close(h2 @ torch.tensor([0.0, 0.0, 1.0], dtype=D),
                               torch.tensor([1.0, 0.0, 0.0], dtype=D), atol=1e-12, rtol=0)
    # normal straight down (lying on the back): the normal gives no heading, the body yaw does
    r3 = rotation_about_axis("x", torch.tensor(math.pi / 2, dtype=D)) @ BACK_REST_FRAME
    h3, ok3 = heading_from_rotation(r3)
    assert bool(ok3)
    torch.testing.assert_close(h3, torch.eye(3, dtype=D), atol=1e-9, rtol=0)
    # no reading (a zero matrix): undefined
    assert not bool(heading_from_rotation(torch.zeros(3, 3, dtype=D))[1])


def test_back_rest_frame_is_the_default_models():
    from empose_core.bodymodel import default_body_model
    from empose_core.sensors.virtual import VirtualSensors

    vs = VirtualSensors(default_body_model(10, dtype=D), "12")
    m = vs.measurements(torch.zeros(1, 1, 22, 3, dtype=D), torch.zeros(10, dtype=D), torch.zeros(1, 1, 3, dtype=D))
    back = m.names.index("back")
    torch.testing.assert_close(m.rotations[0, 0, back], BACK_REST_FRAME, atol=1e-5, rtol=0)
    torch.testing.assert_close(BACK_REST_FRAME @ BACK_REST_FRAME.T, torch.eye(3, dtype=D), atol=1e-12, rtol=0)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, math.pi])
def test_heading_follows_the_body_through_a_deep_forward_bend(yaw):
    """Bending forward from upright to 150 degrees (about the body's lateral axis, with a little roll):
    the heading stays the body's yaw and moves smoothly, where the back normal alone flips by 180
    degrees once it passes vertical; upright frames keep the normal's heading exactly."""
    phi = torch.linspace(0.0, math.radians(150), 301, dtype=D)
    bend = rotation_about_axis("x", phi)  # +x rotation tips the +y axis towards +z: a forward bend
    roll = rotation_about_axis("z", torch.tensor(0.1, dtype=D))
    r = rotation_about_axis("y", torch.tensor(yaw, dtype=D)) @ bend @ roll @ BACK_REST_FRAME
    c, s, ok = heading_terms(r)
    assert bool(ok.all())
    psi = torch.atan2(s, c)
    err = torch.remainder(psi - yaw + math.pi, 2 * math.pi) - math.pi
    assert float(err.abs().max()) < math.radians(8)
    step = torch.remainder(psi[1:] - psi[:-1] + math.pi, 2 * math.pi) - math.pi
    assert float(step.abs().max()) < math.radians(1.5)  # no jump anywhere along the bend
    # the normal alone: forward = -normal projected; it points backwards past vertical
    f = -r[..., :, 2]
    psi_n = torch.atan2(f[..., 0], f[..., 2])
    err_n = torch.remainder(psi_n - yaw + math.pi, 2 * math.pi) - math.pi
    assert float(err_n[-1].abs()) > math.radians(150)
    upright = torch.sqrt(f[..., 0] ** 2 + f[..., 2] ** 2) >= HEADING_BLEND[1]
    assert bool(upright[:50].all())
    torch.testing.assert_close(psi[upright & (err_n.abs() < 1.5)], psi_n[upright & (err_n.abs() < 1.5)],
                               atol=1e-12, rtol=0)


def test_deploy_invariant_to_global_yaw_and_translation():
    gen = torch.Generator().manual_seed(4)
    p, r, m = _stream(gen, b=3, t=9)
    m[1, :3, 0] = False  # back missing at the start of one stream
    m[2, 4:6, 0] = False  # and in the middle of another
    pn, rn, mn, fr = deploy_normalise(p, r, m)
    alpha = torch.tensor([0.7, -2.9, 3.1], dtype=D)
    g = rotation_about_axis("y", alpha)  # (3, 3, 3)
    c = torch.tensor([[1.0, 0.5, -2.0], [-3.0, 0.0, 4.0], [10.0, -1.0, 0.2]], dtype=D)
    p2 = (g[:, None, None] @ p[..., None])[..., 0] + c[:, None, None]
    r2 = g[:, None, None] @ r
    pn2, rn2, mn2, fr2 = deploy_normalise(p2, r2, m)
    assert torch.equal(mn, mn2)
    torch.testing.assert_close(pn2, pn, atol=1e-12, rtol=0)
    torch.testing.assert_close(rn2, rn, atol=1e-12, rtol=0)
    # where the back normal is far from vertical the heading is its direction: the normalised forward
    # direction has no x component (it points along -z where the normal points away from the body yaw)
    v = mn[..., 0]
    f = -r[..., 0, :, 2]
    v = v & (torch.sqrt(f[..., 0] ** 2 + f[..., 2] ** 2) >= HEADING_BLEND[1])
    fwd = -rn[..., 0, :, 2][v]
    assert v.sum() > 5 and fwd[:, 0].abs().max() < 1e-12
    # and sits at the origin
    assert pn[..., 0, :][v].abs().max() < 1e-12


def test_deploy_hold_and_validity():
    gen = torch.Generator().manual_seed(5)
    p, r, m = _stream(gen, b=1, t=6)
    m[0, :2, 0] = False
    m[0, 4, 0] = False
    pn, rn, mn, fr = deploy_normalise(p, r, m)
    assert fr.valid.tolist() == [[False, False, True, True, True, True]]
    assert not mn[0, :2].any() and torch.all(pn[0, :2] == 0) and torch.all(rn[0, :2] == 0)
    # frame 4 holds frame 3's origin and heading
    torch.testing.assert_close(fr.origin[0, 4], p[0, 3, 0])
    torch.testing.assert_close(fr.rotation[0, 4], fr.rotation[0, 3])
    h3, _ = heading_from_rotation(r[0, 3, 0])
    torch.testing.assert_close(fr.rotation[0, 4], h3)
    s = 5
    if m[0, 4, s]:
        torch.testing.assert_close(pn[0, 4, s], h3.T @ (p[0, 4, s] - p[0, 3, 0]), atol=1e-12, rtol=0)
    # masked-out sensors are zero and masked out
    assert torch.all(pn[~mn] == 0) and torch.all(rn[~mn] == 0)
    assert torch.equal(mn, m & fr.valid[..., None])


def test_deploy_is_causal():
    gen = torch.Generator().manual_seed(6)
    p, r, m = _stream(gen, b=1, t=8)
    pn, rn, mn, _ = deploy_normalise(p, r, m)
    p2, r2 = p.clone(), r.clone()
    p2[:, 5:] += 3.0
    r2[:, 5:] = _random_rotations(gen, (1, 3, 12))
    pn2, rn2, _, _ = deploy_normalise(p2, r2, m)
    torch.testing.assert_close(pn2[:, :5], pn[:, :5], atol=0, rtol=0)
    torch.testing.assert_close(rn2[:, :5], rn[:, :5], atol=0, rtol=0)


def test_deploy_targets_round_trip():
    gen = torch.Generator().manual_seed(7)
    p, r, m = _stream(gen, b=2, t=5)
    _, _, _, fr = deploy_normalise(p, r, m)
    root = _random_rotations(gen, (2, 5))
    pelvis = torch.randn(2, 5, 3, generator=gen, dtype=D)
    rn, pn = deploy_normalise_targets(root, pelvis, fr)
    torch.testing.assert_close(rn, fr.rotation.transpose(-1, -2) @ root)
    torch.testing.assert_close(pn[1, 2], fr.rotation[1, 2].T @ (pelvis[1, 2] - fr.origin[1, 2]))
    root2, pelvis2 = deploy_denormalise_targets(rn, pn, fr)
    torch.testing.assert_close(root2, root, atol=1e-12, rtol=0)
    torch.testing.assert_close(pelvis2, pelvis, atol=1e-12, rtol=0)
    # points of the stream itself map back too
    pts = fr.points_to_world(fr.points_to_local(p))
    torch.testing.assert_close(pts, p, atol=1e-12, rtol=0)


def test_streaming_normaliser_equals_batched():
    gen = torch.Generator().manual_seed(8)
    p, r, m = _stream(gen, b=2, t=7)
    m[0, :2, 0] = False
    m[1, 3, 0] = False
    pn, rn, mn, fr = deploy_normalise(p, r, m)
    st = DeployNormaliser()
    for t in range(7):
        a, b_, c, o, h, v = st(p[:, t], r[:, t], m[:, t])
        torch.testing.assert_close(a, pn[:, t], atol=1e-12, rtol=0)
        torch.testing.assert_close(b_, rn[:, t], atol=1e-12, rtol=0)
        assert torch.equal(c, mn[:, t]) and torch.equal(v, fr.valid[:, t])
        torch.testing.assert_close(o, fr.origin[:, t])


def test_normalise_measurements_dispatch_and_errors():
    gen = torch.Generator().manual_seed(9)
    p, r, m = _stream(gen, b=1, t=4)
    meas = SensorMeasurements(p, r, m, SENSOR_NAMES)
    out = normalise_measurements(meas, "deploy")
    pn, _, mn, _ = deploy_normalise(p, r, m)
    torch.testing.assert_close(out.measurements.positions, pn)
    assert out.mode == "deploy" and out.valid.all()
    with pytest.raises(InputError, match="ground-truth"):
        normalise_measurements(meas, "paper")
    with pytest.raises(InputError, match="unknown normalisation mode"):
        normalise_measurements(meas, "fancy")
    no_back = meas.select(["head", "right_lower_arm"])
    with pytest.raises(InputError, match="back"):
        normalise_measurements(no_back, "deploy")
    root, trans = torch.zeros(1, 4, 3, dtype=D), torch.randn(1, 4, 3, dtype=D, generator=gen)
    outp = normalise_measurements(meas, "paper", root_orient=root, trans=trans)
    want = torch.where(m[..., None], p - trans[:, :, None], torch.zeros_like(p))
    torch.testing.assert_close(outp.measurements.positions, want, atol=1e-12, rtol=0)
    # the frame maps back to the world
    back = outp.frame.points_to_world(outp.measurements.positions)
    torch.testing.assert_close(back[m], p[m], atol=1e-12, rtol=0)


def test_deploy_frame_gradients_finite():
    gen = torch.Generator().manual_seed(10)
    p, r, m = _stream(gen, b=1, t=3)
    p.requires_grad_(True)
    pn, rn, _, _ = deploy_normalise(p, r, m)
    (pn.sum() + rn.sum()).backward()
    assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_deploy_frame_root_index_error():
    p = torch.zeros(1, 2, 3, 3, dtype=D)
    r = torch.eye(3, dtype=D).expand(1, 2, 3, 3, 3)
    with pytest.raises(InputError, match="root_index"):
        deploy_frame(p, r, torch.ones(1, 2, 3, dtype=torch.bool), root_index=5)


def test_heading_ok_equals_the_ok_of_heading_terms():
    from empose_core.sensors.normalisation import heading_ok

    gen = torch.Generator().manual_seed(11)
    r = torch.cat([_random_rotations(gen, (200,)), torch.zeros(3, 3, 3, dtype=D),
                   (rotation_about_axis("x", torch.tensor(math.pi, dtype=D)) @ BACK_REST_FRAME)[None]])
    ok = heading_ok(r)
    assert torch.equal(ok, heading_terms(r)[2]) and bool(ok[:200].all()) and not bool(ok[200:203].any())
