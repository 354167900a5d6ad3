"""Skeleton pictures: the 22 SMPL body joints plus EM sensors, drawn headless with matplotlib (Agg).

Everything is drawn with an **orthographic projection** of the SMPL frame (metres; y up, the body
faces +z, +x = the subject's left) onto a picture plane that keeps **y up**. The camera sits at
azimuth ``a`` (degrees) around the y axis and looks at the origin:

* ``a = 0`` (``view='front'``): the camera is on +z, in front of the subject; picture right = +x,
  so the subject's left appears on the viewer's right (as when facing a person);
* ``a = 90`` (``view='side'``): the camera is on +x, on the subject's left; the subject faces left;
* the default ``view=30`` is an oblique front view that shows sideways and forward motion at once.

Picture coordinates of a world point ``p``: ``u = p . (cos a, 0, -sin a)``, ``v = p_y``;
depth towards the camera ``d = p . (sin a, 0, cos a)`` (used for drawing order only).

Colours: the subject's left side is blue, the right side red, the midline dark grey; sensors are
green dots with a short line along their z axis (rotation column 2, the skin normal); sensors
whose mask is False are not drawn. The ground (the plane y = 0) is a thin line.

matplotlib is imported inside the functions (the core's other modules never need it) and only the
Agg canvas is used: no pyplot, no display, no global backend change.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Sequence

import numpy as np
import torch

from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS
from empose_core.errors import InputError

if TYPE_CHECKING:
    from empose_core.bodymodel import BodyModel

__all__ = ["SkeletonFrames", "skeleton_frames", "project", "heading", "draw_skeleton", "preview_strip",
           "VIEWS", "NUM_BODY_JOINTS"]

NUM_BODY_JOINTS = 22
#: Named views -> camera azimuth in degrees (see the module docstring).
VIEWS: dict[str, float] = {"front": 0.0, "side": 90.0, "back": 180.0, "oblique": 30.0}

_LEFT, _RIGHT, _MID = "#1f5fbf", "#c8302c", "#404040"
_SENSOR = "#1a9a3a"


def _side_color(j: int) -> str:
    name = SMPL_BODY_JOINT_NAMES[j]
    return _LEFT if name.startswith("left") else _RIGHT if name.startswith("right") else _MID


class SkeletonFrames(NamedTuple):
    """What one row of a picture needs, as float64 numpy arrays in the SMPL frame (metres).

    Attributes:
        joints: ``(T, 22, 3)`` world joint positions (root translation included).
        sensor_pos: ``(T, S, 3)`` sensor positions, or None.
        sensor_rot: ``(T, S, 3, 3)`` sensor rotations (columns = sensor axes in world), or None.
        sensor_mask: ``(T, S)`` bool, True = drawn; None = all.
        label: a title (the action name, else the id), may be ''.
    """

    joints: np.ndarray
    sensor_pos: np.ndarray | None
    sensor_rot: np.ndarray | None
    sensor_mask: np.ndarray | None
    label: str


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def skeleton_frames(item: Any, body_model: "BodyModel") -> SkeletonFrames:
    """Joint (and sensor) tracks of a clip, for drawing.

    Args:
        item: one of

            * an ``EmposeSequence`` (``smpl_poses`` (F, 66), ``smpl_shape``, ``smpl_trans``,
              ``sensor_pos`` (F, 12, 3), ``sensor_oris``, ``sensor_masks``): joints and sensors;
            * a ``MotionClip`` (``poses`` (T, 22, 3) axis-angle rad, ``betas``, ``trans`` (T, 3)):
              joints only;
            * a :class:`SkeletonFrames` (returned as is).
        body_model: evaluates the joints (its first 22 joints are the SMPL body joints).

    Returns:
        :class:`SkeletonFrames`; the label is ``item.action`` (else ``item.id``, else '').

    Raises:
        InputError: an object of neither kind, or poses that are not 22 joints.
    """
    if isinstance(item, SkeletonFrames):
        return item
    if hasattr(item, "smpl_poses"):
        poses, betas, trans = item.smpl_poses, item.smpl_shape, item.smpl_trans
        sp = getattr(item, "sensor_pos", None)
        sr = getattr(item, "sensor_oris", None)
        sm = getattr(item, "sensor_masks", None)
    elif hasattr(item, "poses"):
        poses, betas, trans = item.poses, getattr(item, "betas", None), getattr(item, "trans", None)
        sp = sr = sm = None
    else:
        raise InputError(f"skeleton_frames: expected an EmposeSequence or a MotionClip, got "
                         f"{type(item).__name__}")
    p = torch.as_tensor(poses, dtype=body_model.dtype, device=body_model.device)
    if p.dim() == 2 and p.shape[1] == 3 * NUM_BODY_JOINTS:
        p = p.reshape(p.shape[0], NUM_BODY_JOINTS, 3)
    if p.dim() != 3 or p.shape[1:] != (NUM_BODY_JOINTS, 3):
        raise InputError(f"skeleton_frames: poses have shape {tuple(p.shape)}, expected (T, 22, 3) "
                         f"or (T, 66) axis-angle")
    t = None if trans is None else torch.as_tensor(trans, dtype=body_model.dtype, device=body_model.device)
    b = None
    if betas is not None:
        b = torch.as_tensor(betas, dtype=body_model.dtype, device=body_model.device).reshape(-1)
        b = b[: body_model.num_betas]
    with torch.no_grad():
        joints = body_model.forward_joints(p, b, t).joints[:, :NUM_BODY_JOINTS]
    label = str(getattr(item, "action", "") or getattr(item, "id", "") or "")
    return SkeletonFrames(_np(joints), None if sp is None else _np(sp).reshape(len(p), -1, 3),
                          None if sr is None else _np(sr).reshape(len(p), -1, 3, 3),
                          None if sm is None else np.asarray(_np(sm) > 0.5).reshape(len(p), -1),
                          label)


def _azimuth(view: str | float) -> float:
    if isinstance(view, str):
        if view not in VIEWS:
            raise InputError(f"view {view!r} is not one of {list(VIEWS)} or an azimuth in degrees")
        return VIEWS[view]
    a = float(view)
    if not math.isfinite(a):
        raise InputError(f"view must be a finite azimuth in degrees, got {view!r}")
    return a


def project(points: np.ndarray | torch.Tensor, view: str | float = 30.0) -> np.ndarray:
    """Orthographic projection onto the picture plane (see the module docstring).

    Args:
        points: ``(..., 3)`` SMPL-frame points, metres.
        view: a name of :data:`VIEWS` or the camera azimuth in degrees about +y (0 = front).

    Returns:
        ``(..., 3)`` float64: picture ``u`` (right), ``v`` (up, = world y), depth ``d`` (towards the
        camera), metres.
    """
    p = _np(points)
    if p.shape[-1:] != (3,):
        raise InputError(f"project: points must have shape (..., 3), got {p.shape}")
    a = math.radians(_azimuth(view))
    u = p[..., 0] * math.cos(a) - p[..., 2] * math.sin(a)
    d = p[..., 0] * math.sin(a) + p[..., 2] * math.cos(a)
    return np.stack([u, p[..., 1], d], axis=-1)


def draw_skeleton(ax: Any, joints: np.ndarray | torch.Tensor,
                  sensor_pos: np.ndarray | torch.Tensor | None = None,
                  sensor_rot: np.ndarray | torch.Tensor | None = None,
                  sensor_mask: np.ndarray | torch.Tensor | None = None,
                  view: str | float = 30.0, axis_length: float = 0.1,
                  center: tuple[float, float] | None = None, half_width: float = 1.0,
                  height: tuple[float, float] = (-0.1, 2.1), ground: bool = True) -> None:
    """Draw one frame on a matplotlib 2-D axes: bones, joints, sensors and their z axes.

    Args:
        ax: a matplotlib ``Axes``.
        joints: ``(22, 3)`` SMPL body joints (world, metres), parents ``SMPL_BODY_PARENTS``.
        sensor_pos: ``(S, 3)`` sensor positions or None; sensor_rot: ``(S, 3, 3)`` (columns =
            sensor axes; column 2 is drawn) or None; sensor_mask: ``(S,)`` bool, False = not drawn.
        view: name of :data:`VIEWS` or camera azimuth in degrees (0 = front).
        axis_length: length of the drawn sensor z axis, metres.
        center: picture ``(u, v)`` at the middle of the panel's horizontal range (v unused);
            default: the projected pelvis.
        half_width: half the horizontal extent of the panel, metres.
        height: vertical range ``(v_min, v_max)`` in metres (world y; y = 0 is the ground).
        ground: draw the ground line y = 0.
    """
    j = _np(joints)
    if j.shape != (NUM_BODY_JOINTS, 3):
        raise InputError(f"draw_skeleton: joints must have shape (22, 3), got {j.shape}")
    pj = project(j, view)
    cu = pj[0, 0] if center is None else float(center[0])
    # back-to-front so that nearer bones are drawn over farther ones
    bones = [(c, SMPL_BODY_PARENTS[c]) for c in range(1, NUM_BODY_JOINTS)]
    bones.sort(key=lambda cp: 0.5 * (pj[cp[0], 2] + pj[cp[1], 2]))
    for c, p in bones:
        ax.plot([pj[p, 0], pj[c, 0]], [pj[p, 1], pj[c, 1]], color=_side_color(c), lw=2.2,
                solid_capstyle="round", zorder=2)
    ax.scatter(pj[:, 0], pj[:, 1], s=7, c=[_side_color(i) for i in range(NUM_BODY_JOINTS)], zorder=3)
    if sensor_pos is not None:
        sp = _np(sensor_pos).reshape(-1, 3)
        m = np.ones(len(sp), bool) if sensor_mask is None else np.asarray(_np(sensor_mask) > 0.5).reshape(-1)
        if m.shape != (len(sp),):
            raise InputError(f"draw_skeleton: sensor_mask has {m.size} entries for {len(sp)} sensors")
        ps = project(sp[m], view)
        if sensor_rot is not None:
            z = _np(sensor_rot).reshape(-1, 3, 3)[m][:, :, 2]
            pe = project(sp[m] + axis_length * z, view)
            for a, b in zip(ps, pe):
                ax.plot([a[0], b[0]], [a[1], b[1]], color=_SENSOR, lw=1.0, zorder=4)
        ax.scatter(ps[:, 0], ps[:, 1], s=12, c=_SENSOR, edgecolors="k", linewidths=0.3, zorder=5)
    if ground:
        ax.axhline(0.0, color="#999999", lw=0.8, zorder=1)
    ax.set_xlim(cu - half_width, cu + half_width)
    ax.set_ylim(*height)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _frame_indices(n_frames: int, k: int) -> list[int]:
    # centres of k equal time slices: skips the T-poses at the very start and end of a clip
    return [min(n_frames - 1, int((i + 0.5) * n_frames / k)) for i in range(k)]


def heading(joints: np.ndarray | torch.Tensor) -> float:
    """Facing direction of a skeleton as a yaw angle about +y (degrees; 0 = facing +z).

    From the hips: forward = (left_hip - right_hip) x y, so a T-pose at rest gives 0 and a body
    turned to face +x gives 90. ``joints``: ``(22, 3)`` SMPL frame.
    """
    j = _np(joints)
    left = j[1] - j[2]
    fx, fz = -left[2], left[0]  # (left x y) for y = (0, 1, 0): (-l_z, 0, l_x)
    return math.degrees(math.atan2(fx, fz))


def preview_strip(clips_or_sequences: Sequence[Any], body_model: "BodyModel",
                  path: str | os.PathLike, frames_per_action: int = 6, view: str | float = 30.0,
                  title: str | None = None, fps: float | None = None, dpi: int = 100,
                  panel_size: float = 1.5, face: bool = True) -> Path:
    """Render a PNG strip: one row per clip (pass one clip per action), frames spread over time.

    Frame ``i`` of ``k`` in a row is the one at the centre of the i-th of k equal time slices.
    Every row is titled with its label (the action name) and each panel with its time in seconds
    (frame index if the frame rate is unknown). The horizontal range of a panel follows the
    pelvis; the vertical range (world y, shown as up) is shared by all panels and covers every
    drawn joint and the ground y = 0; panels are square with one scale for the whole picture.

    Args:
        clips_or_sequences: ``EmposeSequence`` / ``MotionClip`` / :class:`SkeletonFrames` items.
        body_model: the model for the joints (e.g. ``default_body_model(10)``).
        path: the PNG to write (parent folders are created).
        frames_per_action: panels per row (>= 1).
        view: name of :data:`VIEWS` or camera azimuth in degrees (0 = front).
        face: if True (default), ``view`` is relative to each row's subject: the camera turns with
            the subject's :func:`heading` at the clip's first frame, so every row shows the same
            side of the body whatever the clip's heading; False: ``view`` is in world axes.
        title: figure title, or None.
        fps: frame rate for the panel times; default the item's ``fps`` attribute.
        dpi, panel_size: resolution and panel edge in inches.

    Returns:
        the path written.

    Raises:
        InputError: no items, ``frames_per_action < 1``, an item of an unknown kind.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    items = list(clips_or_sequences)
    if not items:
        raise InputError("preview_strip: no clips or sequences to draw")
    if isinstance(frames_per_action, bool) or not isinstance(frames_per_action, int) or frames_per_action < 1:
        raise InputError(f"preview_strip: frames_per_action must be an integer >= 1, "
                         f"got {frames_per_action!r}")
    rows = [skeleton_frames(it, body_model) for it in items]
    k = frames_per_action
    # one vertical range for all rows (same scale everywhere), from the data: works whether or not
    # the clips stand on the ground plane y = 0
    lo = min(0.0, min(float(r.joints[..., 1].min()) for r in rows)) - 0.15
    hi = max(float(r.joints[..., 1].max()) for r in rows) + 0.15
    hi = max(hi, lo + 1.6)
    fig = Figure(figsize=(panel_size * k, panel_size * 1.15 * len(rows) + (0.4 if title else 0.0)), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), k, squeeze=False)
    for r, (row, item) in enumerate(zip(rows, items)):
        n = row.joints.shape[0]
        rate = fps if fps is not None else getattr(item, "fps", None)
        az = _azimuth(view) + (heading(row.joints[0]) if face else 0.0)
        for c, f in enumerate(_frame_indices(n, k)):
            ax = axes[r][c]
            sel = lambda a: None if a is None else a[f]  # noqa: E731
            draw_skeleton(ax, row.joints[f], sel(row.sensor_pos), sel(row.sensor_rot),
                          sel(row.sensor_mask), view=az, half_width=0.5 * (hi - lo),
                          height=(lo, hi))
            ax.set_title(f"{f / rate:.1f} s" if rate else f"frame {f}", fontsize=7, pad=2)
            if c == 0:
                ax.set_ylabel(row.label, fontsize=9, fontweight="bold")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", metadata={"Software": None})
    return out
