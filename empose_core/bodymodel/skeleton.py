"""Joint names and kinematic trees of the SMPL family (SMPL 24, SMPL-H 52, SMPL-X 55 joints).

All SMPL-family joint frames are world-aligned in the rest pose (no rest rotations): the axis-angle
of joint ``j`` is expressed in the rest-pose world axes (SMPL frame: y up, facing +z, +x = the
subject's left). Signs: knee flexion = +x, hip flexion = -x, left hip/shoulder abduction = +z.

Parents are given as tuples of ints with the root's parent = -1; every parent index is smaller than
its child's index (the chain can be evaluated in index order).
"""
from __future__ import annotations

from empose_core.errors import InputError

#: SMPL joints 0..21, shared by SMPL, SMPL-H and SMPL-X (root + 21 body joints, EM-POSE's 22 joints).
SMPL_BODY_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)
SMPL_BODY_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)

#: SMPL (24): the body joints plus one hand joint per side.
SMPL_JOINT_NAMES: tuple[str, ...] = SMPL_BODY_JOINT_NAMES + ("left_hand", "right_hand")
SMPL_PARENTS: tuple[int, ...] = SMPL_BODY_PARENTS + (20, 21)

# Finger order in SMPL-H/SMPL-X files: index, middle, pinky, ring, thumb (not anatomical order).
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")


def _hand(side: str, wrist: int, first: int) -> tuple[tuple[str, ...], tuple[int, ...]]:
    names: list[str] = []
    parents: list[int] = []
    for f, finger in enumerate(_FINGERS):
        base = first + 3 * f
        for k in range(3):
            names.append(f"{side}_{finger}{k + 1}")
            parents.append(wrist if k == 0 else base + k - 1)
    return tuple(names), tuple(parents)


_LH_NAMES, _LH_PARENTS = _hand("left", 20, 22)
_RH_NAMES, _RH_PARENTS = _hand("right", 21, 37)

#: SMPL-H (52): body joints 0..21, left hand 22..36, right hand 37..51.
SMPLH_JOINT_NAMES: tuple[str, ...] = SMPL_BODY_JOINT_NAMES + _LH_NAMES + _RH_NAMES
SMPLH_PARENTS: tuple[int, ...] = SMPL_BODY_PARENTS + _LH_PARENTS + _RH_PARENTS

_XLH_NAMES, _XLH_PARENTS = _hand("left", 20, 25)
_XRH_NAMES, _XRH_PARENTS = _hand("right", 21, 40)

#: SMPL-X (55): body 0..21, jaw 22, left_eye 23, right_eye 24, left hand 25..39, right hand 40..54.
#: Used only when a file has no ``kintree_table`` (the file's table is authoritative); jaw and eyes
#: hang off the head.
SMPLX_JOINT_NAMES: tuple[str, ...] = (
    SMPL_BODY_JOINT_NAMES + ("jaw", "left_eye", "right_eye") + _XLH_NAMES + _XRH_NAMES)
SMPLX_PARENTS: tuple[int, ...] = SMPL_BODY_PARENTS + (15, 15, 15) + _XLH_PARENTS + _XRH_PARENTS

#: Joint count of each model type.
NUM_JOINTS: dict[str, int] = {"smpl": 24, "smplh": 52, "smplx": 55}

_TREES: dict[str, tuple[tuple[str, ...], tuple[int, ...]]] = {
    "smpl": (SMPL_JOINT_NAMES, SMPL_PARENTS),
    "smplh": (SMPLH_JOINT_NAMES, SMPLH_PARENTS),
    "smplx": (SMPLX_JOINT_NAMES, SMPLX_PARENTS),
}


def joint_names_for(model_type: str) -> tuple[str, ...]:
    """The standard joint names of ``model_type`` ('smpl', 'smplh' or 'smplx')."""
    return _tree(model_type)[0]


def parents_for(model_type: str) -> tuple[int, ...]:
    """The standard parent indices (root = -1) of ``model_type`` ('smpl', 'smplh' or 'smplx')."""
    return _tree(model_type)[1]


def _tree(model_type: str) -> tuple[tuple[str, ...], tuple[int, ...]]:
    try:
        return _TREES[model_type]
    except KeyError:
        raise InputError(
            f"model_type: unknown model type {model_type!r}, expected one of {sorted(_TREES)}") from None


for _names, _parents in _TREES.values():  # the tables above are hand-written: check them once
    assert len(_names) == len(_parents) and len(set(_names)) == len(_names)
    assert _parents[0] == -1 and all(0 <= p < j for j, p in enumerate(_parents) if j > 0)
