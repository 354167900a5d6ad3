"""Tests of the procedural motion generator (empose_core.data.motion)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from empose_core.bodymodel import default_body_model
from empose_core.data.motion import (ACTION_NAMES, CHANNEL_LOWER, CHANNEL_UPPER, DEFAULT_DURATIONS_S, MIN_DURATION_S,
                                     MotionClip, channel_index, compose_channels, decompose_channels,
                                     foot_vertex_ids, generate_motion, joint_angles_within_limits, matrix_to_euler,
                                     mirror_poses)
from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix, euler_to_matrix, geodesic_angle, rotation_about_axis

FPS = 60.0
# Long enough for several segments of every action, short enough for a fast test file.
DURATIONS = {a: min(DEFAULT_DURATIONS_S[a], 30.0) for a in ACTION_NAMES}


@pytest.fixture(scope="module")
def model():
    return default_body_model()


@pytest.fixture(scope="module")
def clips():
    return {a: generate_motion(a, duration_s=DURATIONS[a], seed=11 + i) for i, a in enumerate(ACTION_NAMES)}


def _rot(poses: np.ndarray) -> torch.Tensor:
    return axis_angle_to_matrix(torch.as_tensor(poses, dtype=torch.float64))


def _speeds(clip: MotionClip) -> np.ndarray:
    """Angular speed (rad/s) of every local body-joint rotation between frames: (T-1, 21)."""
    r = _rot(clip.poses)
    return (geodesic_angle(r[1:], r[:-1]) * clip.fps)[:, 1:].numpy()


def _feet(model, clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """All foot vertices of both feet: (T, 2, n_max, 3) split into (left, right) arrays."""
    out = []
    with torch.no_grad():
        for ids in foot_vertex_ids(model.data.weights):
            v = model.vertex_subset(ids)(torch.as_tensor(clip.poses), torch.as_tensor(clip.betas),
                                         torch.as_tensor(clip.trans)).vertices
            out.append(v.double().numpy())
    return out[0], out[1]


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return list(zip(edges[::2], edges[1::2]))


# ----------------------------------------------------------------------------- channels and limits
def test_matrix_to_euler_inverts_euler_to_matrix():
    g = torch.Generator().manual_seed(0)
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        a = (torch.rand(500, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 3.0, 6.0], dtype=torch.float64)
        back = matrix_to_euler(euler_to_matrix(a, order), order)
        assert torch.allclose(back, a, atol=1e-9), order


def test_channels_round_trip_inside_limits():
    g = torch.Generator().manual_seed(1)
    lo, hi = torch.tensor(CHANNEL_LOWER), torch.tensor(CHANNEL_UPPER)
    ch = lo + (hi - lo) * torch.rand(2000, 21, 3, generator=g, dtype=torch.float64)
    ch[:, [15, 16], :2] *= 0.7  # inside the shoulders' 175 deg swing cone
    back = decompose_channels(compose_channels(ch))
    assert torch.allclose(back, ch, atol=1e-9)


@pytest.mark.parametrize("joint, channel, deg, bone, expected", [
    ("left_knee", "flexion", 90, (0, -1, 0), (0, 0, -1)),        # shin swings backwards
    ("right_knee", "flexion", 90, (0, -1, 0), (0, 0, -1)),
    ("left_hip", "flexion", 90, (0, -1, 0), (0, 0, 1)),          # thigh forwards
    ("left_hip", "abduction", 90, (0, -1, 0), (1, 0, 0)),        # left leg out to +x
    ("right_hip", "abduction", 90, (0, -1, 0), (-1, 0, 0)),
    ("spine1", "flexion", 90, (0, 1, 0), (0, 0, 1)),             # trunk forwards
    ("left_elbow", "flexion", 90, (1, 0, 0), (0, 0, 1)),         # T-pose forearm forwards
    ("left_ankle", "dorsiflexion", 90, (0, 0, 1), (0, 1, 0)),    # toes up
    ("neck", "rotation_left", 90, (0, 0, 1), (1, 0, 0)),         # face turns to the subject's left
])
def test_channel_sign_conventions(joint, channel, deg, bone, expected):
    ch = torch.zeros(21, 3, dtype=torch.float64)
    ch[[15, 16], 1] = math.pi / 2  # T-pose arms
    r, c = channel_index(joint, channel)
    ch[r, c] = math.radians(deg)
    v = compose_channels(ch)[r] @ torch.tensor(bone, dtype=torch.float64)
    assert torch.allclose(v, torch.tensor(expected, dtype=torch.float64), atol=1e-9)


def test_shoulder_rest_is_abduction_90_and_hanging_is_zero():
    rest = decompose_channels(torch.eye(3, dtype=torch.float64).expand(21, 3, 3).clone())
    r, c = channel_index("left_shoulder", "abduction")
    assert rest[r, c].item() == pytest.approx(math.pi / 2)
    arm = compose_channels(torch.zeros(21, 3, dtype=torch.float64))[r] @ torch.tensor([1.0, 0, 0], dtype=torch.float64)
    assert torch.allclose(arm, torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64), atol=1e-9)


def test_joint_angles_within_limits_flags_the_bad_joint():
    poses = torch.zeros(3, 22, 3, dtype=torch.float64)
    poses[:, 16, 2] = poses[:, 17, 2] = 0.0
    poses[1, 4, 0] = math.radians(-30)   # left knee hyperextended
    poses[2, 12, 1] = math.radians(120)  # neck turned 120 deg
    ok = joint_angles_within_limits(poses)
    assert ok.shape == (3, 21)
    assert ok[0].all()
    assert not ok[1, 3] and ok[1].sum() == 20
    assert not ok[2, 11] and ok[2].sum() == 20


def test_mirror_poses_is_an_involution_and_swaps_sides():
    g = torch.Generator().manual_seed(2)
    p = torch.randn(4, 22, 3, generator=g, dtype=torch.float64) * 0.5
    m = mirror_poses(p)
    assert torch.allclose(mirror_poses(m), p)
    assert torch.allclose(m[:, 1], p[:, 2] * torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))


# ------------------------------------------------------------------------------------ the clips
def test_output_shapes_dtypes_no_nan(clips):
    assert set(clips) == set(ACTION_NAMES)
    for a, c in clips.items():
        t = int(round(DURATIONS[a] * FPS))
        assert c.poses.shape == (t, 22, 3) and c.poses.dtype == np.float32, a
        assert c.trans.shape == (t, 3) and c.trans.dtype == np.float32, a
        assert c.betas.shape == (10,) and c.betas.dtype == np.float32, a
        assert c.contacts.shape == (t, 2) and c.contacts.dtype == bool, a
        assert c.fps == FPS and c.action == a and c.subject
        assert np.isfinite(c.poses).all() and np.isfinite(c.trans).all(), a
        h = c.poses_smplh()
        assert h.shape == (t, 156) and h.dtype == np.float32
        assert np.array_equal(h[:, :66], c.poses.reshape(t, 66)) and not h[:, 66:].any()
        assert np.abs(c.betas).max() <= 2.5


def test_joint_limits_respected(clips):
    total = 0
    for a, c in clips.items():
        ok = joint_angles_within_limits(torch.as_tensor(c.poses))
        bad = (~ok).nonzero()
        assert ok.all(), f"{a}: {len(bad)} joint-frames outside the limits, first {bad[:3].tolist()}"
        total += c.num_frames
    assert total > 10000


def test_starts_and_ends_in_t_pose(clips):
    eye = torch.eye(3, dtype=torch.float64)
    for a, c in clips.items():
        r = _rot(c.poses[[0, -1], 1:])
        ang = torch.rad2deg(geodesic_angle(r, eye.expand_as(r)))
        assert ang.max() < 5.0, f"{a}: {ang.max():.1f} deg"
        # ...and the clip actually moves away from it
        mid = _rot(c.poses[c.num_frames // 2, 1:])
        assert torch.rad2deg(geodesic_angle(mid, eye.expand_as(mid))).max() > 10.0, a


def test_feet_on_the_ground(model, clips):
    for a, c in clips.items():
        left, right = _feet(model, c)
        lowest = np.minimum(left[..., 1].min(-1), right[..., 1].min(-1))
        assert lowest.min() > -0.01, f"{a}: a foot {-lowest.min() * 1000:.1f} mm below the ground"
        touch = c.contacts.any(axis=1)
        assert touch.mean() > 0.5, a
        assert np.abs(lowest[touch]).max() < 0.01, f"{a}: feet not on the ground while in contact"
        for s, v in ((0, left), (1, right)):  # a foot marked in contact really is on the ground
            low = v[..., 1].min(-1)[c.contacts[:, s]]
            assert low.max() < 0.02, f"{a}: foot {s} in contact but {low.max() * 1000:.0f} mm up"


@pytest.mark.parametrize("action", ["walking", "lunges", "lower_body"])
def test_stance_feet_do_not_slide(model, clips, action):
    """Per stance phase (contacts): the toe (ball) joint's horizontal drift, and for walking the summed
    horizontal motion of the contact patch (skating), both under 2 cm."""
    c = clips[action]
    with torch.no_grad():
        toes = model.forward_joints(torch.as_tensor(c.poses), torch.as_tensor(c.betas),
                                    torch.as_tensor(c.trans)).joints[:, [10, 11]].double().numpy()
    feet = _feet(model, c)
    n_phases, worst_toe, worst_skate = 0, 0.0, 0.0
    for s in range(2):
        v = feet[s]
        for b, e in _intervals(c.contacts[:, s]):
            if e - b < 3:
                continue
            n_phases += 1
            d = np.linalg.norm(toes[b:e, s][:, [0, 2]] - toes[b, s][[0, 2]], axis=1)
            worst_toe = max(worst_toe, float(d.max()))
            # skating: horizontal motion of the contact patch (the vertices within 5 mm of the lowest
            # in two consecutive frames), summed over the stance phase
            skate = 0.0
            for t in range(b, e - 1):
                m = (v[t, :, 1] < v[t, :, 1].min() + 0.005) & (v[t + 1, :, 1] < v[t + 1, :, 1].min() + 0.005)
                if m.any():
                    skate += float(np.linalg.norm((v[t + 1, m][:, [0, 2]] - v[t, m][:, [0, 2]]).mean(0)))
            worst_skate = max(worst_skate, skate)
    assert n_phases >= (20 if action == "walking" else 2)
    assert worst_toe < 0.02, f"{action}: stance toe joint moved {worst_toe * 1000:.1f} mm"
    if action == "walking":  # long stances of the exercises accumulate LBS creep of the ball while rolling
        assert worst_skate < 0.02, f"{action}: contact patch skated {worst_skate * 1000:.1f} mm in one stance"


def test_walking_moves_and_alternates(clips):
    c = clips["walking"]
    path = np.linalg.norm(np.diff(c.trans[:, [0, 2]], axis=0), axis=1).sum()
    assert path > 3.0
    single = c.contacts[:, 0] ^ c.contacts[:, 1]
    assert single.mean() > 0.2 and c.contacts.any(axis=1).all()


def test_jumping_jacks_leave_the_ground(model, clips):
    c = clips["jumping_jacks"]
    air = ~c.contacts.any(axis=1)
    assert 0.05 < air.mean() < 0.6
    left, right = _feet(model, c)
    lowest = np.minimum(left[..., 1].min(-1), right[..., 1].min(-1))
    peak = max(lowest[b:e].max() for b, e in _intervals(air))
    assert 0.02 < peak < 0.2
    # arms overhead in the open phase: some frame with the shoulders raised above 150 deg
    r = _rot(c.poses[:, 16])
    arm = (r @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))[:, 1]
    assert arm.max() > 0.8


def test_sitting_reaches_the_seat(model, clips):
    c = clips["sitting"]
    seat = c.info["seat_height"]
    assert 0.42 <= seat <= 0.50
    with torch.no_grad():
        pelvis = model.forward_joints(torch.as_tensor(c.poses), torch.as_tensor(c.betas),
                                      torch.as_tensor(c.trans)).joints[:, 0, 1].numpy()
    seated = pelvis < seat + 0.15
    assert seated.mean() > 0.3
    assert c.contacts[seated].all(axis=1).mean() > 0.5  # feet mostly on the ground while seated


def test_angular_speeds_plausible(clips):
    # the T-pose intro/outro (<= 2.5 s each) is the same for every action: compare what lies between
    trim = int(2.5 * FPS)
    sp = {a: _speeds(c)[trim:-trim] for a, c in clips.items()}
    p95 = {a: float(np.percentile(s.max(axis=1), 95)) for a, s in sp.items()}  # fastest joint per frame
    arms_se = sp["arms"][:, [15, 16, 17, 18]]  # shoulders and elbows
    fast_se = sp["arms_fast"][:, [15, 16, 17, 18]]
    assert p95["arms_fast"] > 2.0 * p95["arms"]
    assert np.percentile(arms_se, 99) < 3.0
    assert 3.0 < np.percentile(fast_se, 99) and fast_se.max() < 12.0
    others = [v for a, v in p95.items() if a != "calibration"]
    assert p95["calibration"] < min(others), p95
    assert p95["calibration"] < 1.2


def test_deterministic_and_seed_dependent():
    a = generate_motion("lunges", duration_s=8.0, seed=5)
    b = generate_motion("lunges", duration_s=8.0, seed=5)
    c = generate_motion("lunges", duration_s=8.0, seed=6)
    assert a.poses.tobytes() == b.poses.tobytes() and a.trans.tobytes() == b.trans.tobytes()
    assert a.betas.tobytes() == b.betas.tobytes() and np.array_equal(a.contacts, b.contacts)
    assert not np.array_equal(a.poses, c.poses) and not np.array_equal(a.betas, c.betas)


def test_overrides_keep_the_other_random_choices():
    a = generate_motion("arms", duration_s=6.0, seed=3)
    b = generate_motion("arms", duration_s=6.0, seed=3, mirror=not a.mirrored)
    assert b.mirrored != a.mirrored
    assert a.info["speed"] == b.info["speed"] and a.info["heading"] == b.info["heading"]
    assert np.array_equal(a.betas, b.betas)


def test_mirror_swaps_sides():
    a = generate_motion("walking", duration_s=25.0, seed=7, mirror=False, heading=0.0)
    b = generate_motion("walking", duration_s=25.0, seed=7, mirror=True, heading=0.0)
    assert not a.mirrored and b.mirrored
    ra = _rot(mirror_poses(torch.as_tensor(a.poses, dtype=torch.float64)).numpy())
    ang = torch.rad2deg(geodesic_angle(ra, _rot(b.poses)))
    assert ang.max() < 0.5
    assert np.allclose(b.trans[:, 0], -a.trans[:, 0], atol=1e-3) and np.allclose(b.trans[:, 1:], a.trans[:, 1:], atol=1e-3)
    assert np.array_equal(b.contacts, a.contacts[:, ::-1])
    # the clip itself is not left/right symmetric, so the check above means something
    assert np.abs(a.poses[:, 1] - a.poses[:, 2] * np.array([1, -1, -1])).max() > 0.2


def test_heading_turns_the_whole_clip():
    a = generate_motion("walking", duration_s=8.0, seed=4, heading=0.0)
    b = generate_motion("walking", duration_s=8.0, seed=4, heading=1.0)
    rot = rotation_about_axis("y", torch.tensor(1.0, dtype=torch.float64))
    assert np.allclose(a.poses[:, 1:], b.poses[:, 1:], atol=1e-4)
    ang = geodesic_angle(rot @ _rot(a.poses[:, 0]), _rot(b.poses[:, 0]))
    assert ang.max() < 1e-4
    j0 = default_body_model().rest_joints(torch.as_tensor(a.betas)[None])[0, 0].double().numpy()
    expect = (rot.numpy() @ (a.trans.astype(np.float64) + j0).T).T - j0
    assert np.allclose(b.trans, expect, atol=1e-4)


def test_given_betas_are_used():
    c = generate_motion("calibration", duration_s=5.0, seed=0, betas=[1.0, -0.5])
    assert np.array_equal(c.betas, np.array([1.0, -0.5] + [0.0] * 8, dtype=np.float32))


def test_unknown_action_and_bad_arguments():
    with pytest.raises(InputError) as e:
        generate_motion("dancing")
    msg = str(e.value)
    assert "dancing" in msg and all(a in msg for a in ACTION_NAMES)
    with pytest.raises(InputError, match="duration_s"):
        generate_motion("walking", duration_s=1.0)
    with pytest.raises(InputError, match="seed"):
        generate_motion("walking", seed=-1)
    with pytest.raises(InputError, match="betas"):
        generate_motion("walking", betas=np.zeros((2, 10)))
    with pytest.raises(InputError, match="speed"):
        generate_motion("walking", speed=5.0)


@pytest.mark.parametrize("fps", [30.0, 60.0])
def test_shortest_clips_and_other_frame_rates(fps):
    for a in ACTION_NAMES:
        c = generate_motion(a, duration_s=MIN_DURATION_S, fps=fps, seed=1)
        assert c.num_frames == int(round(MIN_DURATION_S * fps)) and c.fps == fps
        assert joint_angles_within_limits(torch.as_tensor(c.poses)).all(), a
