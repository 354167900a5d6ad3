"""A URDF human of the current body shape, and SMPL joint rotations as its revolute joint angles.

URDF has only one-DoF joints, so every SMPL ball joint j (1..21) becomes a chain of three revolute
joints ``<name>_<a0>``, ``<name>_<a1>``, ``<name>_<a2>`` (axes of :data:`EULER_ORDERS` ``[name]``, e.g.
``left_hip_x``, ``left_hip_z``, ``left_hip_y``) through two massless links ``<name>_1`` and ``<name>_2``
to the link ``<name>`` (the SMPL joint frame). The first joint of the chain sits at the rest offset
``J_j(betas) - J_parent(betas)`` (metres) in the parent link, with no rest rotation: SMPL joint frames
are world-aligned in the rest pose (SMPL axes: x = the subject's left, y up, z forward). The root link
is ``pelvis``; its pose is not a joint (robot_state_publisher skips floating joints), the estimator
publishes it on ``/tf``.

Joint angles: the local rotation of joint j is written as intrinsic Euler angles of its order,
``R_j = R_a0(q0) R_a1(q1) R_a2(q2)`` (:func:`empose_core.data.motion.channels.matrix_to_euler`), which is
exactly what the chain of revolute joints composes. The middle angle is in [-pi/2, pi/2]; near +-pi/2
(gimbal lock) the outer angles jump although the rotation is continuous. The orders put the
smallest anatomical range in the middle (e.g. hip abduction, elbow carrying angle); the direct TF of
the estimator (quaternions) has no such problem and is the primary output.

Forward kinematics of the URDF text (:func:`urdf_forward_kinematics`) is implemented independently of
the generator (it parses the XML), so the tests check the URDF a consumer reads.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS
from empose_core.errors import InputError

NUM_JOINTS = 22
ROOT_LINK = "pelvis"

#: Intrinsic Euler order of every SMPL body joint 1..21 (the axis sequence of its three revolute joints).
EULER_ORDERS: dict[str, str] = {
    "left_hip": "XZY", "right_hip": "XZY",        # flexion, abduction (middle, <= 45 deg), rotation
    "spine1": "XZY", "spine2": "XZY", "spine3": "XZY", "neck": "XZY", "head": "XZY",
    "left_knee": "XYZ", "right_knee": "XYZ",      # flexion up to 140 deg first
    "left_ankle": "XZY", "right_ankle": "XZY",
    "left_foot": "XYZ", "right_foot": "XYZ",
    "left_collar": "ZYX", "right_collar": "ZYX",
    "left_shoulder": "ZXY", "right_shoulder": "ZXY",  # elevation, twist (middle), then swing about y
    "left_elbow": "YZX", "right_elbow": "YZX",    # flexion, carrying angle (middle), pronation
    "left_wrist": "ZYX", "right_wrist": "ZYX",
}

_BONE_RADIUS = 0.025
_JOINT_RADIUS = 0.035


def _order(j: int) -> str:
    return EULER_ORDERS[SMPL_BODY_JOINT_NAMES[j]]


def urdf_joint_names() -> tuple[str, ...]:
    """The 63 revolute joint names, in JointState order: SMPL joints 1..21, three per joint in chain order."""
    names = []
    for j in range(1, NUM_JOINTS):
        for a in _order(j):
            names.append(f"{SMPL_BODY_JOINT_NAMES[j]}_{a.lower()}")
    return tuple(names)


URDF_JOINT_NAMES: tuple[str, ...] = urdf_joint_names()
_ORDER_GROUPS: dict[str, list[int]] = {}
for _j in range(1, NUM_JOINTS):
    _ORDER_GROUPS.setdefault(_order(_j), []).append(_j - 1)


def _np(x: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    a = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise InputError(f"{name}: shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: NaN or infinite values")
    return a


def link_offsets(rest_joints: Any) -> np.ndarray:
    """``(22, 3)`` rest joints (metres, SMPL frame) -> ``(22, 3)`` offsets from each joint's parent
    (row 0 = the pelvis itself)."""
    j = _np(rest_joints, "rest_joints", (NUM_JOINTS, 3))
    out = j.copy()
    for k in range(1, NUM_JOINTS):
        out[k] = j[k] - j[SMPL_BODY_PARENTS[k]]
    return out


def _xyz(v: Sequence[float]) -> str:
    return " ".join(f"{float(c):.6f}" for c in v)


def _rpy_z_to(d: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy (fixed-axis: R = Rz(y) Ry(p) Rx(r)) of a rotation taking +z to the direction ``d``."""
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        return (0.0, 0.0, 0.0)
    x, y, z = d / n
    pitch = math.atan2(math.hypot(x, y), z)  # Rz(yaw) Ry(pitch) z = (cos yaw sin p, sin yaw sin p, cos p)
    yaw = math.atan2(y, x) if math.hypot(x, y) > 1e-12 else 0.0
    return (0.0, pitch, yaw)


def human_urdf(rest_joints: Any, name: str = "empose_human") -> str:
    """The URDF text of the human with rest joints ``rest_joints``.

    Args:
        rest_joints: ``(22, 3)`` rest-pose joint positions (metres, SMPL frame) of the body shape,
            e.g. ``BodyModel.rest_joints(betas)[0, :22]``.
        name: the robot name.

    Returns:
        URDF XML: links ``pelvis`` ... ``right_wrist`` (SMPL names), intermediate links ``<joint>_1``,
        ``<joint>_2``, revolute joints :data:`URDF_JOINT_NAMES` (limits +-pi, the middle axis +-pi/2);
        visuals: a sphere per joint and a cylinder per bone (no inertias: for display and TF only).
    """
    off = link_offsets(rest_joints)
    robot = ET.Element("robot", name=name)
    children: dict[int, list[int]] = {k: [] for k in range(NUM_JOINTS)}
    for k in range(1, NUM_JOINTS):
        children[SMPL_BODY_PARENTS[k]].append(k)

    def link(lname: str, j: int | None) -> None:
        el = ET.SubElement(robot, "link", name=lname)
        if j is None:
            return
        vis = ET.SubElement(el, "visual")
        ET.SubElement(vis, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(ET.SubElement(vis, "geometry"), "sphere", radius=f"{_JOINT_RADIUS}")
        for c in children[j]:
            d = off[c]
            length = float(np.linalg.norm(d))
            if length < 1e-6:
                continue
            vis = ET.SubElement(el, "visual")
            ET.SubElement(vis, "origin", xyz=_xyz(d / 2.0), rpy=_xyz(_rpy_z_to(d)))
            ET.SubElement(ET.SubElement(vis, "geometry"), "cylinder", radius=f"{_BONE_RADIUS}",
                          length=f"{length:.6f}")

    link(ROOT_LINK, 0)
    for k in range(1, NUM_JOINTS):
        jname = SMPL_BODY_JOINT_NAMES[k]
        parent = SMPL_BODY_JOINT_NAMES[SMPL_BODY_PARENTS[k]]
        chain = [parent, f"{jname}_1", f"{jname}_2", jname]
        for i, axis in enumerate(_order(k)):
            if i < 2:
                link(chain[i + 1], None)
            else:
                link(chain[i + 1], k)
            joint = ET.SubElement(robot, "joint", name=f"{jname}_{axis.lower()}", type="revolute")
            ET.SubElement(joint, "parent", link=chain[i])
            ET.SubElement(joint, "child", link=chain[i + 1])
            ET.SubElement(joint, "origin", xyz=_xyz(off[k] if i == 0 else (0.0, 0.0, 0.0)), rpy="0 0 0")
            ET.SubElement(joint, "axis", xyz={"X": "1 0 0", "Y": "0 1 0", "Z": "0 0 1"}[axis])
            lim = math.pi / 2 if i == 1 else math.pi
            ET.SubElement(joint, "limit", lower=f"{-lim:.6f}", upper=f"{lim:.6f}", effort="0", velocity="100")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def rest_joints_for(betas: Any = None, body_model: Any = None) -> np.ndarray:
    """``(22, 3)`` rest joints (metres) of ``betas`` ``(K,)`` (None = mean shape) on ``body_model``
    (None = the embedded default model with 10 betas)."""
    if body_model is None:
        from empose_core.bodymodel import default_body_model

        body_model = default_body_model(num_betas=10)
    b = None
    if betas is not None:
        b = torch.as_tensor(np.asarray(betas, dtype=np.float64) if not isinstance(betas, torch.Tensor) else betas)
        b = b.to(dtype=body_model.dtype, device=body_model.device).reshape(1, -1)
    with torch.no_grad():
        rj = body_model.rest_joints(b)[0, :NUM_JOINTS]
    return rj.detach().cpu().double().numpy()


def urdf_for_betas(betas: Any = None, body_model: Any = None, name: str = "empose_human") -> str:
    """:func:`human_urdf` for a shape (see :func:`rest_joints_for`)."""
    return human_urdf(rest_joints_for(betas, body_model), name=name)


def joint_angles(local_rotations: Any) -> np.ndarray:
    """SMPL local rotations -> the 63 revolute angles (radians) in :data:`URDF_JOINT_NAMES` order.

    Args:
        local_rotations: ``(..., 21, 3, 3)`` rotations of joints 1..21 relative to their parents, or
            ``(..., 22, 3, 3)`` including the root (ignored).

    Returns:
        ``(..., 63)`` float64 radians.
    """
    from empose_core.data.motion.channels import matrix_to_euler

    r = torch.as_tensor(local_rotations, dtype=torch.float64) if not isinstance(local_rotations, torch.Tensor) \
        else local_rotations.double()
    if r.shape[-3:] == (NUM_JOINTS, 3, 3):
        r = r[..., 1:, :, :]
    if r.shape[-3:] != (NUM_JOINTS - 1, 3, 3):
        raise InputError(f"local_rotations: shape {tuple(r.shape)}, expected (..., 21, 3, 3) or (..., 22, 3, 3)")
    out = torch.empty(r.shape[:-3] + (NUM_JOINTS - 1, 3), dtype=torch.float64)
    for order, rows in _ORDER_GROUPS.items():  # one call per Euler order instead of per joint
        out[..., rows, :] = matrix_to_euler(r[..., rows, :, :], order)
    return out.reshape(r.shape[:-3] + (3 * (NUM_JOINTS - 1),)).cpu().numpy()


def joint_angles_from_pose(pose: Any) -> np.ndarray:
    """``(..., 22, 3)`` SMPL axis-angle pose (root + 21 joints, radians) -> ``(..., 63)`` revolute angles."""
    from empose_core.rotations import axis_angle_to_matrix

    p = torch.as_tensor(pose, dtype=torch.float64) if not isinstance(pose, torch.Tensor) else pose.double()
    if p.shape[-2:] != (NUM_JOINTS, 3):
        raise InputError(f"pose: shape {tuple(p.shape)}, expected (..., 22, 3) axis-angle")
    return joint_angles(axis_angle_to_matrix(p[..., 1:, :]))


def local_rotations_from_global(global_rotations: Any) -> torch.Tensor:
    """``(22, 3, 3)`` world joint rotations -> ``(22, 3, 3)`` local ones (``G_parent^T G_j``; row 0 = G_0)."""
    g = torch.as_tensor(global_rotations, dtype=torch.float64) if not isinstance(global_rotations, torch.Tensor) \
        else global_rotations.double()
    if g.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise InputError(f"global_rotations: shape {tuple(g.shape)}, expected (..., 22, 3, 3)")
    parents = torch.tensor([0] + list(SMPL_BODY_PARENTS[1:]), dtype=torch.long)
    loc = g[..., parents, :, :].transpose(-1, -2) @ g
    loc[..., 0, :, :] = g[..., 0, :, :]
    return loc


# ----------------------------------------------------------------------------------------------------------
# forward kinematics of a URDF text (independent of the generator)


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def urdf_forward_kinematics(urdf: str, positions: Mapping[str, float],
                            root_rotation: Any = None, root_translation: Any = None
                            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Pose of every link of a URDF (revolute, continuous, prismatic and fixed joints).

    Args:
        urdf: URDF XML text.
        positions: joint name -> position (rad or m); missing movable joints are 0.
        root_rotation: ``(3, 3)`` rotation of the root link (None = identity).
        root_translation: ``(3,)`` position of the root link (None = 0).

    Returns:
        link name -> (rotation (3, 3), translation (3,)) in the root's parent frame.

    Raises:
        InputError: not a URDF, a joint referencing an unknown link, or not exactly one root link.
    """
    try:
        robot = ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise InputError(f"urdf: not valid XML ({exc})") from None
    links = [el.get("name") for el in robot.findall("link")]
    joints = robot.findall("joint")
    child_of = {j.find("child").get("link"): j for j in joints}
    roots = [lk for lk in links if lk not in child_of]
    if len(roots) != 1:
        raise InputError(f"urdf: expected one root link, found {roots}")
    rot0 = np.eye(3) if root_rotation is None else _np(root_rotation, "root_rotation", (3, 3))
    t0 = np.zeros(3) if root_translation is None else _np(root_translation, "root_translation", (3,))
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {roots[0]: (rot0, t0)}

    def pose(lk: str) -> tuple[np.ndarray, np.ndarray]:
        if lk in out:
            return out[lk]
        j = child_of.get(lk)
        if j is None:
            raise InputError(f"urdf: link {lk!r} is not connected")
        pr, pt = pose(j.find("parent").get("link"))
        o = j.find("origin")
        xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
        r = pr @ _rpy_matrix(rpy)
        t = pt + pr @ xyz
        kind = j.get("type")
        q = float(positions.get(j.get("name"), 0.0))
        ax_el = j.find("axis")
        axis = np.array([float(v) for v in (ax_el.get("xyz") if ax_el is not None else "1 0 0").split()])
        if kind in ("revolute", "continuous"):
            r = r @ _axis_rotation(axis, q)
        elif kind == "prismatic":
            t = t + r @ (axis / np.linalg.norm(axis) * q)
        elif kind != "fixed":
            raise InputError(f"urdf: joint {j.get('name')!r} has unsupported type {kind!r}")
        out[lk] = (r, t)
        return out[lk]

    for lk in links:
        pose(lk)
    return out
