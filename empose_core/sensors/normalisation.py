"""Normalisation of sensor streams (and of the matching SMPL targets) before they reach a model.

Two modes. Both map world quantities into a per-frame reference frame ``(o(t), H(t))``:

    p^n = H(t)^T (p - o(t)),        R^n = H(t)^T R,

and back with ``p = H(t) p^n + o(t)``, ``R = H(t) R^n`` (:class:`NormalisationFrame`).

``paper`` (reference-spec 3.5, supplement 2.1; reproduces the EM-POSE numbers; needs ground truth)
    ``R0`` = GT root orientation of the first frame of the sequence/window, ``trans(t)`` = GT SMPL
    translation. Sensors: ``p^n(t) = R0^T (p(t) - trans(t))``, ``R^n(t) = R0^T R(t)``, i.e.
    ``H = R0``, ``o(t) = trans(t)``. SMPL side: ``trans <- 0``, ``root(t) <- R0^T root(t)`` (axis-angle,
    angle in [0, pi]). With ``pelvis_aware=True`` the sensor side uses
    ``p^n = R0^T (p - trans - J0) + J0`` (``o(t) = trans(t) + (I - R0) J0``), which is exactly where
    the normalised SMPL mesh puts a vertex (SMPL rotates the root about the rest pelvis ``J0(beta)``),
    so real and synthetic sensors agree; the reference formula differs from it by the constant bias
    ``(I - R0^T) J0(beta)``. Off by default to reproduce the paper.

``deploy`` (sensors only, causal, no ground truth; the default of the live system)
    Root proxy = the ``back`` sensor. Origin ``o(t)`` = its position. Heading ``H(t) = R_y(psi)``, the
    rotation about the world up axis +y with ``psi = atan2(f_x, f_z)``, where
    ``f = -(third column of R_back)`` is the forward direction (the back sensor's normal points out
    of the back) projected on the x-z plane; so ``H^T f`` points along +z, the SMPL facing direction.
    That direction is ill-conditioned when the normal is near vertical and flips by 180 degrees when
    it passes vertical (a deep forward bend). So :func:`heading_terms` also computes the yaw
    ``psi_b`` of the body rotation ``R_back M^T`` (``M`` = :data:`BACK_REST_FRAME`, the back sensor's
    rest-pose frame; yaw = twist about +y, ``2 atan2(q_y, q_w)``), which stays defined through a bend;
    flips ``f`` when it points away from ``psi_b`` (more than 90 degrees); and moves from ``f``'s
    heading to ``psi_b`` as ``|f_xz|`` falls from ``HEADING_BLEND[1]`` to ``HEADING_BLEND[0]``. For a
    normal within 60 degrees of horizontal (every upright frame) the heading is exactly ``f``'s.
    If the back sensor is missing in a frame (or neither direction is defined), the last valid
    origin/heading is held; frames before the first valid reading are marked
    invalid (their outputs are zero and their mask False). Targets: ``R_root^n = H^T R_root``,
    ``pelvis^n = H^T (pelvis - o)``. Exactly invariant to a global rotation about +y and a global
    translation of the whole scene.

All functions take ``(..., T, S, 3)`` positions (metres), ``(..., T, S, 3, 3)`` rotations (columns =
sensor axes) and ``(..., T, S)`` bool masks; masked-out sensors come back zero-filled. Frames: SMPL
y-up world.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import torch

from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.sets import ROOT_PROXY_SENSOR, canonical_sensor_name

MODES = ("paper", "deploy")


@dataclass(frozen=True)
class NormalisationFrame:
    """Per-frame reference frame of a normalisation: ``x^n = H^T (x - o)``.

    Attributes:
        origin: ``(..., T, 3)`` metres, world frame.
        rotation: ``(..., T, 3, 3)`` H (deploy: a heading about +y; paper: R0 repeated over T).
        valid: ``(..., T)`` bool, False where no reference was available yet (deploy only).
    """

    origin: torch.Tensor
    rotation: torch.Tensor
    valid: torch.Tensor

    def points_to_local(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., T, N, 3)`` world points -> normalised points ``H^T (x - o)``."""
        h = self.rotation[..., None, :, :]
        return (h.transpose(-1, -2) @ (x - self.origin[..., None, :])[..., None])[..., 0]

    def points_to_world(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., T, N, 3)`` normalised points -> world points ``H x + o``."""
        return (self.rotation[..., None, :, :] @ x[..., None])[..., 0] + self.origin[..., None, :]

    def rotations_to_local(self, r: torch.Tensor) -> torch.Tensor:
        """``(..., T, N, 3, 3)`` world rotations -> ``H^T R``."""
        return self.rotation[..., None, :, :].transpose(-1, -2) @ r

    def rotations_to_world(self, r: torch.Tensor) -> torch.Tensor:
        """``(..., T, N, 3, 3)`` normalised rotations -> ``H R``."""
        return self.rotation[..., None, :, :] @ r


def _check_stream(positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
                  check_finite: bool) -> None:
    if positions.dim() < 3 or positions.shape[-1] != 3:
        raise InputError(f"positions must have shape (..., T, S, 3), got {tuple(positions.shape)}")
    if rotations.shape != positions.shape[:-1] + (3, 3):
        raise InputError(f"rotations must have shape {tuple(positions.shape[:-1]) + (3, 3)}, "
                         f"got {tuple(rotations.shape)}")
    if mask.shape != positions.shape[:-1]:
        raise InputError(f"mask must have shape {tuple(positions.shape[:-1])}, got {tuple(mask.shape)}")
    if mask.dtype != torch.bool:
        raise InputError(f"mask must be bool, got {mask.dtype}")
    if check_finite:
        bad = (~torch.isfinite(positions).all(-1) | ~torch.isfinite(rotations).flatten(-2).all(-1)) & mask
        n = int(bad.sum())
        if n:
            raise InputError(f"sensor stream: {n} valid (masked-in) readings contain NaN or inf")


def _check_frame_shape(positions: torch.Tensor, root_orient: torch.Tensor) -> None:
    if root_orient.shape[:-1] != positions.shape[:-2]:
        raise InputError(f"root_orient/trans must have shape {tuple(positions.shape[:-2]) + (3,)} to match "
                         f"positions {tuple(positions.shape)}, got {tuple(root_orient.shape)}")


def _apply(positions, rotations, mask, frame: NormalisationFrame):
    m = mask & frame.valid[..., None]
    p = frame.points_to_local(torch.where(m[..., None], positions, torch.zeros_like(positions)))
    r = frame.rotations_to_local(torch.where(m[..., None, None], rotations, torch.zeros_like(rotations)))
    p = torch.where(m[..., None], p, torch.zeros_like(p))
    r = torch.where(m[..., None, None], r, torch.zeros_like(r))
    return p, r, m


# ----------------------------------------------------------------------------------------- paper

def paper_frame(root_orient: torch.Tensor, trans: torch.Tensor, pelvis_aware: bool = False,
                rest_pelvis: torch.Tensor | None = None) -> NormalisationFrame:
    """The ``paper`` reference frame: ``H = R0`` (GT root of frame 0), ``o(t) = trans(t)``
    (``+ (I - R0) J0`` if ``pelvis_aware``).

    Args:
        root_orient: ``(..., T, 3)`` GT root axis-angle (rad), world frame.
        trans: ``(..., T, 3)`` GT SMPL translation (metres).
        pelvis_aware: use the pelvis-aware origin (module docstring).
        rest_pelvis: ``(..., 3)`` rest pelvis joint J0(beta) (metres), needed when ``pelvis_aware``.
    """
    if root_orient.dim() < 2 or root_orient.shape[-1] != 3 or root_orient.shape[-2] < 1:
        raise InputError(f"root_orient must have shape (..., T, 3) with T >= 1, got {tuple(root_orient.shape)}")
    if trans.shape != root_orient.shape:
        raise InputError(f"trans must have shape {tuple(root_orient.shape)} like root_orient, "
                         f"got {tuple(trans.shape)}")
    if not (torch.isfinite(root_orient).all() and torch.isfinite(trans).all()):
        raise InputError("root_orient/trans contain NaN or inf")
    r0 = axis_angle_to_matrix(root_orient[..., 0, :])  # (..., 3, 3)
    h = r0[..., None, :, :].expand(root_orient.shape[:-1] + (3, 3))
    origin = trans
    if pelvis_aware:
        if rest_pelvis is None:
            raise InputError("pelvis_aware=True needs rest_pelvis = J0(betas), shape (..., 3)")
        j0 = rest_pelvis.to(trans.dtype)
        if j0.shape[-1:] != (3,):
            raise InputError(f"rest_pelvis must have shape (..., 3), got {tuple(j0.shape)}")
        shift = j0 - (r0 @ j0[..., None])[..., 0]  # (I - R0) J0
        origin = trans + shift[..., None, :]
    valid = torch.ones(root_orient.shape[:-1], dtype=torch.bool, device=trans.device)
    return NormalisationFrame(origin, h, valid)


def paper_normalise_sensors(positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
                            root_orient: torch.Tensor, trans: torch.Tensor, pelvis_aware: bool = False,
                            rest_pelvis: torch.Tensor | None = None, check_finite: bool = True
                            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``paper`` mode, sensor side: ``p^n = R0^T (p - trans(t))``, ``R^n = R0^T R``.

    Args:
        positions ``(..., T, S, 3)``, rotations ``(..., T, S, 3, 3)``, mask ``(..., T, S)`` bool;
        root_orient ``(..., T, 3)`` GT root axis-angle; trans ``(..., T, 3)`` GT translation;
        pelvis_aware / rest_pelvis ``(..., 3)``: see :func:`paper_frame`.
    Returns:
        normalised positions, rotations (zero where masked out) and the mask.
    """
    _check_stream(positions, rotations, mask, check_finite)
    _check_frame_shape(positions, root_orient)
    frame = paper_frame(root_orient.to(positions.dtype), trans.to(positions.dtype), pelvis_aware,
                        rest_pelvis)
    return _apply(positions, rotations, mask, frame)


def paper_normalise_smpl(root_orient: torch.Tensor, trans: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """``paper`` mode, SMPL side: ``root(t) <- R0^T root(t)``, ``trans <- 0``.

    Args:
        root_orient: ``(..., T, 3)`` axis-angle (rad); trans: ``(..., T, 3)`` metres.
    Returns:
        root ``(..., T, 3)`` axis-angle with angle in [0, pi] (frame 0 becomes identity), zeros like trans.
    """
    if root_orient.dim() < 2 or root_orient.shape[-1] != 3:
        raise InputError(f"root_orient must have shape (..., T, 3), got {tuple(root_orient.shape)}")
    r = axis_angle_to_matrix(root_orient)
    r0 = r[..., :1, :, :]
    return matrix_to_axis_angle(r0.transpose(-1, -2) @ r), torch.zeros_like(trans)


# ---------------------------------------------------------------------------------------- deploy

#: The back sensor's frame in the rest pose (columns: tangent, bitangent, normal; SMPL axes, the body
#: facing +z) of the embedded default body model at beta = 0, as built by the virtual sensors
#: (test_normalisation checks it against the model). Only the deep-bend part of the heading uses it.
def _nearest_rotation(m: torch.Tensor) -> torch.Tensor:
    u, _, vt = torch.linalg.svd(m)
    return u @ vt


BACK_REST_FRAME = _nearest_rotation(torch.tensor([[0.867324, 0.497748, -0.000014],
                                                  [0.488308, -0.850848, 0.193918],
                                                  [0.096514, -0.168199, -0.981018]], dtype=torch.float64))
#: ``(h0, h1)``: the heading is the back normal's for ``|f_xz| >= h1`` and the body yaw for ``<= h0``.
HEADING_BLEND = (0.25, 0.5)


_MIN_BODY_YAW = 1e-6


def _body_yaw_vector(rotation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(b00 + b22, b02 - b20)`` of ``B = R M^T`` (``M`` = :data:`BACK_REST_FRAME`): the unnormalised
    (cos, sin) of the body yaw, see :func:`heading_terms`."""
    m = BACK_REST_FRAME.to(rotation)
    r0, r2 = rotation[..., 0, :], rotation[..., 2, :]
    cb = (r0 * m[0]).sum(-1) + (r2 * m[2]).sum(-1)
    sb = (r0 * m[2]).sum(-1) - (r2 * m[0]).sum(-1)
    return cb, sb


def heading_ok(rotation: torch.Tensor, min_horizontal: float = 1e-3) -> torch.Tensor:
    """The ``ok`` of :func:`heading_terms` alone (fewer operations, for checks outside the model graph)."""
    fx, fz = rotation[..., 0, 2], rotation[..., 2, 2]
    cb, sb = _body_yaw_vector(rotation)
    return (torch.sqrt(fx * fx + fz * fz) > min_horizontal) | (torch.sqrt(cb * cb + sb * sb) > _MIN_BODY_YAW)


def heading_terms(rotation: torch.Tensor, min_horizontal: float = 1e-3
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``cos(psi)``, ``sin(psi)`` and ``ok`` of the deploy heading of back-sensor rotations ``(..., 3, 3)``
    (module docstring: the back normal's horizontal direction, flipped where it points away from the
    body yaw, blended into the body yaw as the normal nears vertical). ``ok`` is False where no
    direction is defined (``|f_xz| < min_horizontal`` and a body turned upside down); there
    ``(cos, sin) = (1, 0)``. Shapes ``(...)``. Element-wise operations only (also the compiled
    per-frame graph of the streaming estimator uses it)."""
    fx, fz = -rotation[..., 0, 2], -rotation[..., 2, 2]
    h = torch.sqrt(fx * fx + fz * fz)
    ok_n = h > min_horizontal
    hs = torch.where(ok_n, h, torch.ones_like(h))
    sin_n = torch.where(ok_n, fx / hs, torch.zeros_like(h))
    cos_n = torch.where(ok_n, fz / hs, torch.ones_like(h))
    # body yaw psi_b = 2 atan2(q_y, q_w) of B = R M^T; with 4 q_w^2 = 1 + tr B, 4 q_y^2 = 1 - b00 + b11 - b22
    # and 4 q_w q_y = b02 - b20: (cos, sin) psi_b = (b00 + b22, b02 - b20) / (1 + b11), i.e. that vector
    # normalised (undefined only for a body upside down, b11 = -1). Five entries of B, as row dots.
    cb, sb = _body_yaw_vector(rotation)
    nb = torch.sqrt(cb * cb + sb * sb)
    ok_b = nb > _MIN_BODY_YAW
    nbs = torch.where(ok_b, nb, torch.ones_like(nb))
    cos_b = torch.where(ok_b, cb / nbs, torch.ones_like(nb))
    sin_b = torch.where(ok_b, sb / nbs, torch.zeros_like(nb))
    flip = ok_b & (cos_n * cos_b + sin_n * sin_b < 0)
    sign = torch.where(flip, -torch.ones_like(h), torch.ones_like(h))
    h0, h1 = HEADING_BLEND
    w = ((h - h0) / (h1 - h0)).clamp(0.0, 1.0)
    w = torch.where(ok_b, w, torch.where(ok_n, torch.ones_like(w), torch.zeros_like(w)))
    c = w * sign * cos_n + (1 - w) * cos_b
    s = w * sign * sin_n + (1 - w) * sin_b
    ok = ok_n | ok_b
    n = torch.sqrt(c * c + s * s)
    ns = torch.where(ok, n, torch.ones_like(n))
    return torch.where(ok, c / ns, torch.ones_like(n)), torch.where(ok, s / ns, torch.zeros_like(n)), ok


def heading_from_rotation(rotation: torch.Tensor, min_horizontal: float = 1e-3
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """Heading ``R_y(psi)`` from the back sensor's rotation (:func:`heading_terms`).

    Args:
        rotation: ``(..., 3, 3)`` back-sensor rotation (columns = sensor axes; column 2 = the normal,
            pointing out of the back).
        min_horizontal: below this length of the x-z part of the forward direction the normal gives
            no heading (the body yaw still may; where neither does: flagged False, identity returned).
    Returns:
        ``H (..., 3, 3)`` with ``H e_z`` = the horizontal forward direction, and ``ok (...)`` bool.
    """
    c, s, ok = heading_terms(rotation, min_horizontal)
    o, one = torch.zeros_like(c), torch.ones_like(c)
    hm = torch.stack([c, o, s, o, one, o, -s, o, c], dim=-1).reshape(c.shape + (3, 3))
    return hm, ok


def _hold_last(values: torch.Tensor, ok: torch.Tensor, feat_dims: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Causal hold along the time axis (dim -1 of ``ok``): value of the last frame <= t with ok."""
    t = ok.shape[-1]
    ar = torch.arange(t, device=ok.device).expand(ok.shape)
    last = torch.cummax(torch.where(ok, ar, torch.full_like(ar, -1)), dim=-1).values
    have = last >= 0
    idx = last.clamp_min(0)
    idx = idx.reshape(idx.shape + (1,) * feat_dims).expand(ok.shape + values.shape[ok.dim():])
    return torch.gather(values, ok.dim() - 1, idx), have


def deploy_frame(positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
                 root_index: int = 0, min_horizontal: float = 1e-3) -> NormalisationFrame:
    """The causal ``deploy`` reference frame from the root-proxy sensor (index ``root_index`` in S).

    Args:
        positions ``(..., T, S, 3)``, rotations ``(..., T, S, 3, 3)``, mask ``(..., T, S)``.
    Returns:
        :class:`NormalisationFrame` with origin ``(..., T, 3)``, heading ``(..., T, 3, 3)`` (identity
        where invalid) and valid ``(..., T)``; frame t depends only on frames <= t.
    """
    s = positions.shape[-2]
    if not -s <= root_index < s:
        raise InputError(f"root_index {root_index} out of range for {s} sensors")
    p_root = positions[..., root_index, :]
    r_root = rotations[..., root_index, :, :]
    m_root = mask[..., root_index]
    p_root = torch.where(m_root[..., None], p_root, torch.zeros_like(p_root))
    r_root = torch.where(m_root[..., None, None], r_root, torch.zeros_like(r_root))
    h, ok = heading_from_rotation(r_root, min_horizontal)
    origin, _ = _hold_last(p_root, m_root, 1)
    heading, valid = _hold_last(h, m_root & ok, 2)
    origin = torch.where(valid[..., None], origin, torch.zeros_like(origin))
    eye = torch.eye(3, dtype=heading.dtype, device=heading.device).expand(heading.shape)
    heading = torch.where(valid[..., None, None], heading, eye)
    return NormalisationFrame(origin, heading, valid)


def deploy_normalise(positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
                     root_index: int = 0, min_horizontal: float = 1e-3, check_finite: bool = True
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, NormalisationFrame]:
    """``deploy`` mode: ``p^n = H^T (p - o)``, ``R^n = H^T R`` with the causal back-sensor frame.

    Args:
        positions ``(..., T, S, 3)``, rotations ``(..., T, S, 3, 3)``, mask ``(..., T, S)`` bool;
        root_index: position of the ``back`` sensor in S (0 in both reference sets).
    Returns:
        positions, rotations (zero-filled where the returned mask is False), mask ``(..., T, S)`` =
        input mask AND frame valid, and the :class:`NormalisationFrame`.
    """
    _check_stream(positions, rotations, mask, check_finite)
    frame = deploy_frame(positions, rotations, mask, root_index, min_horizontal)
    p, r, m = _apply(positions, rotations, mask, frame)
    return p, r, m, frame


def deploy_normalise_targets(root_rotation: torch.Tensor, pelvis: torch.Tensor,
                             frame: NormalisationFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """Training targets in the deploy frame: ``H^T R_root`` and ``H^T (pelvis - o)``.

    Args:
        root_rotation: ``(..., T, 3, 3)`` world root orientation (global rotation of the pelvis joint).
        pelvis: ``(..., T, 3)`` world pelvis joint position (metres; trans + posed J0).
    """
    return (frame.rotations_to_local(root_rotation[..., None, :, :])[..., 0, :, :],
            frame.points_to_local(pelvis[..., None, :])[..., 0, :])


def deploy_denormalise_targets(root_rotation_n: torch.Tensor, pelvis_n: torch.Tensor,
                               frame: NormalisationFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`deploy_normalise_targets`: ``H R^n`` and ``H p^n + o`` (world)."""
    return (frame.rotations_to_world(root_rotation_n[..., None, :, :])[..., 0, :, :],
            frame.points_to_world(pelvis_n[..., None, :])[..., 0, :])


class DeployNormaliser:
    """Streaming (one frame at a time) ``deploy`` normalisation with the same hold rule as
    :func:`deploy_normalise`; the state is the last valid origin/heading per stream.

    Call with positions ``(..., S, 3)``, rotations ``(..., S, 3, 3)``, mask ``(..., S)`` for one frame;
    returns ``(p^n, R^n, mask, origin (..., 3), heading (..., 3, 3), valid (...))``.
    """

    def __init__(self, root_index: int = 0, min_horizontal: float = 1e-3):
        self.root_index = root_index
        self.min_horizontal = min_horizontal
        self.reset()

    def reset(self) -> None:
        """Forget the held reference (the next frames are invalid until the back sensor is seen)."""
        self._origin: torch.Tensor | None = None
        self._heading: torch.Tensor | None = None
        self._have_o: torch.Tensor | None = None
        self._have_h: torch.Tensor | None = None

    def __call__(self, positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor):
        _check_stream(positions[..., None, :, :], rotations[..., None, :, :, :], mask[..., None, :], True)
        i = self.root_index
        m = mask[..., i]
        p_root = torch.where(m[..., None], positions[..., i, :], torch.zeros_like(positions[..., i, :]))
        r_root = torch.where(m[..., None, None], rotations[..., i, :, :],
                             torch.zeros_like(rotations[..., i, :, :]))
        h, ok = heading_from_rotation(r_root, self.min_horizontal)
        ok = ok & m
        if self._origin is None or self._origin.shape != p_root.shape:
            self._origin = torch.zeros_like(p_root)
            self._heading = torch.eye(3, dtype=h.dtype, device=h.device).expand(h.shape).clone()
            self._have_o = torch.zeros_like(m)
            self._have_h = torch.zeros_like(m)
        self._origin = torch.where(m[..., None], p_root, self._origin)
        self._heading = torch.where(ok[..., None, None], h, self._heading)
        self._have_o = self._have_o | m
        self._have_h = self._have_h | ok
        valid = self._have_h
        origin = torch.where(valid[..., None], self._origin, torch.zeros_like(self._origin))
        frame = NormalisationFrame(origin[..., None, :], self._heading[..., None, :, :], valid[..., None])
        p, r, mm = _apply(positions[..., None, :, :], rotations[..., None, :, :, :], mask[..., None, :], frame)
        return p[..., 0, :, :], r[..., 0, :, :, :], mm[..., 0, :], origin, self._heading, valid


# ---------------------------------------------------------------------------------- one entry

@dataclass(frozen=True)
class NormalisedMeasurements:
    """Result of :func:`normalise_measurements`.

    Attributes:
        measurements: the normalised stream (zero-filled where its mask is False).
        frame: the reference frame used (maps model outputs back to the world).
        mode: 'paper' or 'deploy'.
    """

    measurements: SensorMeasurements
    frame: NormalisationFrame
    mode: str

    @property
    def valid(self) -> torch.Tensor:
        """``(..., T)`` bool, frames that have a reference frame."""
        return self.frame.valid


def normalise_measurements(meas: SensorMeasurements, mode: str = "deploy", *,
                           root_orient: torch.Tensor | None = None, trans: torch.Tensor | None = None,
                           pelvis_aware: bool = False, rest_pelvis: torch.Tensor | None = None,
                           root_sensor: str = ROOT_PROXY_SENSOR, min_horizontal: float = 1e-3
                           ) -> NormalisedMeasurements:
    """Normalise a :class:`SensorMeasurements` stream in ``mode`` ('deploy' or 'paper').

    'paper' needs the GT ``root_orient (..., T, 3)`` and ``trans (..., T, 3)`` (and ``rest_pelvis``
    when ``pelvis_aware``); 'deploy' needs the ``root_sensor`` in the stream.
    """
    if mode == "paper":
        if root_orient is None or trans is None:
            raise InputError("normalisation mode 'paper' needs the ground-truth root_orient and trans")
        _check_stream(meas.positions, meas.rotations, meas.mask, True)
        _check_frame_shape(meas.positions, root_orient)
        dt = meas.positions.dtype
        frame = paper_frame(root_orient.to(dt), trans.to(dt), pelvis_aware, rest_pelvis)
        p, r, m = _apply(meas.positions, meas.rotations, meas.mask, frame)
    elif mode == "deploy":
        root = canonical_sensor_name(root_sensor, what="root_sensor")
        if root not in meas.names:
            raise InputError(f"normalisation mode 'deploy' needs the {root!r} sensor; the stream has "
                             f"{list(meas.names)}")
        p, r, m, frame = deploy_normalise(meas.positions, meas.rotations, meas.mask,
                                          meas.names.index(root), min_horizontal)
    else:
        raise InputError(f"unknown normalisation mode {mode!r}; use one of {list(MODES)}")
    return NormalisedMeasurements(replace(meas, positions=p, rotations=r, mask=m), frame, mode)


def sensor_names_root_index(names: Sequence[str], root_sensor: str = ROOT_PROXY_SENSOR) -> int:
    """Index of the root-proxy sensor in ``names`` (InputError if absent)."""
    root = canonical_sensor_name(root_sensor, what="root_sensor")
    canon = [canonical_sensor_name(n) for n in names]
    if root not in canon:
        raise InputError(f"sensor list {list(names)} has no root-proxy sensor {root!r}")
    return canon.index(root)
