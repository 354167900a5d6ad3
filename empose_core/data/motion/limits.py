"""Anatomical channels and joint limits of the 21 SMPL body joints.

Every body joint (SMPL joints 1..21; the root is unlimited) is driven by three anatomical channels,
each a signed angle in radians about one rest-pose world axis of the SMPL frame (y up, facing +z,
+x = the subject's left). All SMPL joint frames are world-aligned at rest (T-pose), so an axis here
is also the joint's local axis. A channel's value is positive in its anatomical direction (the
channel name), e.g. ``flexion``; ``signs`` gives the axis sign of that direction for this joint.
Paired joints are mirror images: the right side has the signs of its y and z axes flipped (the
body-models.md 1.3 convention: knee flexion = +x, hip flexion = -x, left hip/shoulder abduction =
+z, trunk flexion = +x, neck axial rotation = y), so mirroring a pose swaps the channel rows of the
left and right joints and negates the y/z-axis channels of the midline joints.

Two compositions (fixed per joint, see :mod:`empose_core.data.motion.channels`):

* ``euler``: intrinsic Euler angles in ``order`` (``R = R_a(c0) R_b(c1) R_c(c2)``, the order of
  ``empose_core.rotations.euler_to_matrix``); the first axis is the main hinge of the joint.
* ``swing_twist`` (hips, shoulders): ``R = exp(swing) @ R_y(twist) @ Q0`` with the swing vector
  ``(s_x flexion, 0, s_z abduction)`` (horizontal, i.e. perpendicular to the hanging limb) and the
  twist about the hanging limb's axis (y). ``Q0`` takes the rest limb to the anatomical neutral:
  identity for the hips (legs hang at rest), ``R_z(-+90 deg)`` for the shoulders, because SMPL's rest
  has the arms horizontal (T-pose): anatomical abduction 90 deg *is* the T-pose and arms hanging at
  the sides are abduction 0 (about -80 to -90 deg about +-z from the rest). Flexion and abduction
  are then the two components of an exponential-map swing: the swing angle is the limb's elevation
  from hanging and the swing direction its plane (0 = forward flexion, 90 deg = abduction).

Limits (degrees in the table, radians in the arrays) follow body-models.md 6.1 (active range of
motion), with these decisions:

* spine: the totals (flexion 80, extension 25, lateral bend +-35, axial rotation +-45) are split
  40/30/30 % over spine1/spine2/spine3; neck + head (flexion 50, extension 60, lateral +-45,
  rotation +-70) are split 50/50 over neck and head.
* ankle dorsiflexion goes to 30 deg, not 20: the same section asks for 20-30 deg of (weight-bearing)
  dorsiflexion in squats, which is larger than the active non-weight-bearing range.
* shoulder abduction goes down to -60 deg (adduction across the body) so that crossed arms and
  horizontal adduction in front of the chest (40 deg past the midline at 90 deg elevation) are
  reachable in the exponential-map swing; the swing angle itself is capped at 175 deg (hips: 130).
* forearm pronation/supination (+-80) is the elbow's twist about the forearm axis; the wrist keeps
  flexion/extension, radial/ulnar deviation and a small twist.
* channels the table does not mention get a small range so that the 1-3 deg naturalness noise has
  room: knee valgus +-3, elbow carrying angle +-3, wrist twist +-10, toe ad/abduction and inversion
  +-3, clavicle axial rotation +-5, knee axial rotation +-10 (table).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: SMPL body joints 1..21 (index into a ``(22, 3)`` pose; ``channel row = joint - 1``).
BODY_JOINTS: tuple[int, ...] = tuple(range(1, 22))

#: (left, right) SMPL joint index pairs.
LEFT_RIGHT_PAIRS: tuple[tuple[int, int], ...] = ((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17),
                                                 (18, 19), (20, 21))


@dataclass(frozen=True)
class JointChannels:
    """The three channels of one SMPL body joint.

    ``axes``: the rest-frame axis of each channel ('x', 'y', 'z'); ``signs``: the axis sign of the
    channel's positive (anatomical) direction for this joint; ``lower_deg``/``upper_deg``: limits.
    For ``kind == 'euler'`` the channels are composed in the order of ``axes`` (``order``).
    For ``kind == 'swing_twist'`` the axes are fixed to (x, z, y) = (flexion, abduction, internal
    rotation) and ``rest_offset_deg`` is the angle of ``Q0 = R_z(rest_offset_deg)``.
    """

    joint: int
    name: str
    kind: str
    channels: tuple[str, str, str]
    axes: tuple[str, str, str]
    signs: tuple[int, int, int]
    lower_deg: tuple[float, float, float]
    upper_deg: tuple[float, float, float]
    max_swing_deg: float = 180.0
    rest_offset_deg: float = 0.0

    @property
    def order(self) -> str:
        """Euler order string for ``empose_core.rotations.euler_to_matrix`` (e.g. ``'XZY'``)."""
        return "".join(self.axes).upper()


def _mirror_signs(axes: tuple[str, str, str], signs: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(-s if a in ("y", "z") else s for a, s in zip(axes, signs))  # type: ignore[return-value]


def _pair(left: int, right: int, base: str, kind: str, channels, axes, left_signs, lower, upper,
          max_swing: float = 180.0, left_rest_offset: float = 0.0) -> list[JointChannels]:
    return [
        JointChannels(left, f"left_{base}", kind, channels, axes, left_signs, lower, upper, max_swing,
                      left_rest_offset),
        JointChannels(right, f"right_{base}", kind, channels, axes, _mirror_signs(axes, left_signs), lower,
                      upper, max_swing, -left_rest_offset),
    ]


def _spine(joint: int, name: str, frac: float, total_flex: float, total_ext: float, total_lat: float,
           total_rot: float) -> JointChannels:
    return JointChannels(joint, name, "euler", ("flexion", "lateral_bend_left", "rotation_left"),
                         ("x", "z", "y"), (1, -1, 1),
                         (-total_ext * frac, -total_lat * frac, -total_rot * frac),
                         (total_flex * frac, total_lat * frac, total_rot * frac))


def _build_table() -> tuple[JointChannels, ...]:
    specs: list[JointChannels] = []
    specs += _pair(1, 2, "hip", "swing_twist", ("flexion", "abduction", "internal_rotation"), ("x", "z", "y"),
                   (-1, 1, -1), (-25.0, -25.0, -45.0), (120.0, 45.0, 40.0), max_swing=130.0)
    specs += _pair(4, 5, "knee", "euler", ("flexion", "internal_rotation", "valgus"), ("x", "y", "z"),
                   (1, -1, 1), (-5.0, -10.0, -3.0), (140.0, 10.0, 3.0))
    specs += _pair(7, 8, "ankle", "euler", ("dorsiflexion", "inversion", "adduction"), ("x", "z", "y"),
                   (-1, -1, -1), (-45.0, -15.0, -15.0), (30.0, 30.0, 15.0))
    specs += _pair(10, 11, "foot", "euler", ("toe_extension", "adduction", "inversion"), ("x", "y", "z"),
                   (-1, -1, -1), (-20.0, -3.0, -3.0), (45.0, 3.0, 3.0))
    specs += _pair(13, 14, "collar", "euler", ("elevation", "protraction", "rotation"), ("z", "y", "x"),
                   (1, -1, 1), (-5.0, -15.0, -5.0), (20.0, 15.0, 5.0))
    specs += _pair(16, 17, "shoulder", "swing_twist", ("flexion", "abduction", "internal_rotation"),
                   ("x", "z", "y"), (-1, 1, -1), (-50.0, -60.0, -90.0), (170.0, 170.0, 70.0),
                   max_swing=175.0, left_rest_offset=-90.0)
    specs += _pair(18, 19, "elbow", "euler", ("flexion", "carrying", "pronation"), ("y", "z", "x"),
                   (-1, 1, 1), (-5.0, -3.0, -80.0), (145.0, 3.0, 80.0))
    specs += _pair(20, 21, "wrist", "euler", ("flexion", "radial_deviation", "twist"), ("z", "y", "x"),
                   (-1, -1, 1), (-65.0, -30.0, -10.0), (70.0, 20.0, 10.0))
    specs.append(_spine(3, "spine1", 0.4, 80.0, 25.0, 35.0, 45.0))
    specs.append(_spine(6, "spine2", 0.3, 80.0, 25.0, 35.0, 45.0))
    specs.append(_spine(9, "spine3", 0.3, 80.0, 25.0, 35.0, 45.0))
    for joint, name in ((12, "neck"), (15, "head")):
        specs.append(JointChannels(joint, name, "euler", ("flexion", "lateral_bend_left", "rotation_left"),
                                   ("x", "z", "y"), (1, -1, 1), (-30.0, -22.5, -35.0), (25.0, 22.5, 35.0)))
    specs.sort(key=lambda s: s.joint)
    assert tuple(s.joint for s in specs) == BODY_JOINTS
    return tuple(specs)


#: One entry per SMPL body joint 1..21, in joint order (``JOINT_CHANNELS[j - 1].joint == j``).
JOINT_CHANNELS: tuple[JointChannels, ...] = _build_table()

#: Channel limits in radians, ``(21, 3)``, row ``j - 1`` for SMPL joint ``j``.
CHANNEL_LOWER: np.ndarray = np.radians(np.array([s.lower_deg for s in JOINT_CHANNELS], dtype=np.float64))
CHANNEL_UPPER: np.ndarray = np.radians(np.array([s.upper_deg for s in JOINT_CHANNELS], dtype=np.float64))
#: Maximum swing angle (rad) of the swing-twist joints, ``inf`` for the Euler joints, ``(21,)``.
MAX_SWING: np.ndarray = np.array([math.radians(s.max_swing_deg) if s.kind == "swing_twist" else np.inf
                                  for s in JOINT_CHANNELS], dtype=np.float64)
CHANNEL_LOWER.setflags(write=False)
CHANNEL_UPPER.setflags(write=False)
MAX_SWING.setflags(write=False)


def channel_index(joint: str | int, channel: str) -> tuple[int, int]:
    """``(row, column)`` of a named channel in a ``(..., 21, 3)`` channel array.

    ``joint``: SMPL joint name (e.g. ``'left_knee'``) or index 1..21. Raises KeyError if unknown.
    """
    for s in JOINT_CHANNELS:
        if s.joint == joint or s.name == joint:
            return s.joint - 1, s.channels.index(channel)
    raise KeyError(f"unknown body joint {joint!r}")


def limits_table() -> list[dict]:
    """The limits as rows (for docs and reports): joint, channel, axis, sign, lower/upper in degrees."""
    rows = []
    for s in JOINT_CHANNELS:
        for c in range(3):
            rows.append({"joint": s.name, "channel": s.channels[c], "axis": s.axes[c], "sign": s.signs[c],
                         "lower_deg": s.lower_deg[c], "upper_deg": s.upper_deg[c], "kind": s.kind})
    return rows


def mirror_channels_np(ch: np.ndarray) -> np.ndarray:
    """Mirror (left/right swap) a ``(..., 21, 3)`` channel array (radians); numpy, returns a copy.

    Paired joints swap rows (their channels are already mirror-symmetric); midline joints negate
    the channels about the y and z axes (lateral bend, axial rotation).
    """
    out = np.array(ch, copy=True)
    for left, right in LEFT_RIGHT_PAIRS:
        out[..., left - 1, :] = ch[..., right - 1, :]
        out[..., right - 1, :] = ch[..., left - 1, :]
    for s in JOINT_CHANNELS:
        if not s.name.startswith(("left_", "right_")):
            for c, a in enumerate(s.axes):
                if a in ("y", "z"):
                    out[..., s.joint - 1, c] = -ch[..., s.joint - 1, c]
    return out
