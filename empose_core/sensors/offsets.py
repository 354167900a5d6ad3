"""Subject offsets O_p = {t_s, r_s}: where each real sensor sits relative to its virtual site frame.

Model (reference-spec 3.4, the paper's Eq. 3/4 as implemented): with the site position ``p~`` and
frame ``R~`` of sensor s,

    p_s = p~_s + R~_s t_s        (t_s in the vertex-local frame, metres)
    R_s = R~_s r_s               (right multiplication)

The per-subject file ``<subject>_offsets.npz`` (EM-POSE format) holds ``means`` (12, 3), ``covs``
(12, 3, 3) (m^2, the Gaussian fitted to the per-frame t(t) of the calibration sequence), ``r``
(12, 3, 3) and ``vertex_ids`` (12,), in S_ORDER. Calibration (supplement Sec. 1): per frame
``t(t) = R~^T (p_meas - p~)``, ``R(t) = R~^T R_meas``; ``t`` = the mean of t(t), ``r`` = the chordal
rotation average of R(t), ``covs`` = the covariance of t(t).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from empose_core.errors import DataFileError, InputError
from empose_core.geometry import rotation_average
from empose_core.rotations import axis_angle_to_matrix, quaternion_to_matrix
from empose_core.sensors.sets import SENSOR_NAMES, SensorSetSpec, get_sensor_set
from empose_core.sensors.sites import SMPLH_SITE_VERTEX_IDS

_KEYS = ("means", "covs", "r", "vertex_ids")


@dataclass(frozen=True)
class SubjectOffsets:
    """Per-sensor offsets of one subject (S sensors, S = 12 for a full file).

    Attributes:
        means: ``(S, 3)`` float64, mean translational offset t_s in the site frame (metres).
        covs: ``(S, 3, 3)`` float64, covariance of t_s (m^2).
        r: ``(S, 3, 3)`` float64, rotational offset r_s (R = R~ r).
        vertex_ids: ``(S,)`` int64, the site vertices the offsets were measured against.
        subject: subject id (e.g. '0402').
        names: sensor names of the S rows (default: the 12 in S_ORDER).
    """

    means: torch.Tensor
    covs: torch.Tensor
    r: torch.Tensor
    vertex_ids: torch.Tensor
    subject: str = ""
    names: tuple[str, ...] = field(default=SENSOR_NAMES)

    def __post_init__(self) -> None:
        s = len(self.names)
        want = {"means": (s, 3), "covs": (s, 3, 3), "r": (s, 3, 3), "vertex_ids": (s,)}
        for k, shape in want.items():
            if tuple(getattr(self, k).shape) != shape:
                raise InputError(f"SubjectOffsets {self.subject!r}: {k} has shape "
                                 f"{tuple(getattr(self, k).shape)}, expected {shape}")

    @property
    def num_sensors(self) -> int:
        return len(self.names)

    @classmethod
    def from_npz(cls, path: str | os.PathLike, subject: str | None = None) -> "SubjectOffsets":
        """Read an EM-POSE ``<subject>_offsets.npz``; ``subject`` defaults to the part of the file name
        before ``_offsets``.

        Raises:
            DataFileError: missing/unreadable file, missing keys, wrong shapes, NaN/inf, ``r`` not
                rotations, ``covs`` not symmetric positive semi-definite. The message names the file.
        """
        p = Path(path)
        if subject is None:
            subject = p.name[:-len("_offsets.npz")] if p.name.endswith("_offsets.npz") else p.stem
        if not p.is_file():
            raise DataFileError(f"{p}: offsets file not found")
        try:
            with np.load(p, allow_pickle=False) as z:
                missing = [k for k in _KEYS if k not in z.files]
                if missing:
                    raise DataFileError(f"{p}: missing key(s) {missing} (an offsets file has "
                                        f"{list(_KEYS)}; found {sorted(z.files)})")
                arrs = {k: np.asarray(z[k]) for k in _KEYS}
        except DataFileError:
            raise
        except Exception as e:  # zip/format errors from numpy
            raise DataFileError(f"{p}: not a readable npz file ({type(e).__name__}: {e})") from None
        want = {"means": (12, 3), "covs": (12, 3, 3), "r": (12, 3, 3), "vertex_ids": (12,)}
        for k, shape in want.items():
            a = arrs[k]
            if k == "vertex_ids" and a.size == 12:
                a = arrs[k] = a.reshape(12)
            if a.shape != shape:
                raise DataFileError(f"{p}: key {k!r} has shape {a.shape}, expected {shape}")
            if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
                raise DataFileError(f"{p}: key {k!r} has non-numeric dtype {a.dtype}")
            if not np.isfinite(a.astype(np.float64)).all():
                raise DataFileError(f"{p}: key {k!r} contains NaN or inf")
        vid = arrs["vertex_ids"]
        if not np.all(np.asarray(vid, dtype=np.float64) == np.round(vid.astype(np.float64))):
            raise DataFileError(f"{p}: key 'vertex_ids' holds non-integer values")
        r = arrs["r"].astype(np.float64)
        err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-1, -2))
        bad = np.nonzero((err > 1e-3) | (np.linalg.det(r) <= 0))[0]
        if bad.size:
            raise DataFileError(f"{p}: key 'r' entries {bad.tolist()} are not rotation matrices")
        c = arrs["covs"].astype(np.float64)
        scale = np.abs(c).max(axis=(-1, -2)) + 1e-30
        asym = np.abs(c - np.swapaxes(c, -1, -2)).max(axis=(-1, -2)) / scale
        eig_min = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2))).min(-1) / scale
        bad = np.nonzero((asym > 1e-4) | (eig_min < -1e-6))[0]
        if bad.size:
            raise DataFileError(f"{p}: key 'covs' entries {bad.tolist()} are not symmetric "
                                f"positive semi-definite")
        return cls(torch.as_tensor(arrs["means"], dtype=torch.float64).clone(),
                   torch.as_tensor(c, dtype=torch.float64).clone(),
                   torch.as_tensor(r, dtype=torch.float64).clone(),
                   torch.as_tensor(vid.astype(np.int64)), subject, SENSOR_NAMES)

    def to_npz(self, path: str | os.PathLike) -> None:
        """Write the EM-POSE offsets format (float64 arrays, int64 vertex_ids); needs all 12 sensors
        in S_ORDER."""
        if self.names != SENSOR_NAMES:
            raise InputError(f"to_npz({path}): the offsets format holds the 12 sensors in S_ORDER; "
                             f"these offsets have {list(self.names)}")
        np.savez(Path(path), means=self.means.detach().cpu().double().numpy(),
                 covs=self.covs.detach().cpu().double().numpy(),
                 r=self.r.detach().cpu().double().numpy(),
                 vertex_ids=self.vertex_ids.detach().cpu().long().numpy())

    def select(self, sensor_set: SensorSetSpec) -> "SubjectOffsets":
        """Rows for the sensors of ``sensor_set``, in its order; InputError for absent sensors."""
        ss = get_sensor_set(sensor_set)
        missing = [n for n in ss.names if n not in self.names]
        if missing:
            raise InputError(f"offsets of subject {self.subject!r} have no sensors {missing}")
        idx = torch.tensor([self.names.index(n) for n in ss.names], dtype=torch.long)
        return SubjectOffsets(self.means[idx], self.covs[idx], self.r[idx], self.vertex_ids[idx],
                              self.subject, ss.names)

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
           ) -> "SubjectOffsets":
        """Copy with the float tensors cast to ``dtype`` and everything moved to ``device``."""
        f = dict(dtype=dtype, device=device) if dtype is not None else dict(device=device)
        return SubjectOffsets(self.means.to(**f), self.covs.to(**f), self.r.to(**f),
                              self.vertex_ids.to(device=device), self.subject, self.names)


def apply_offsets(p_site: torch.Tensor, r_site: torch.Tensor, t: torch.Tensor, r: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Real-sensor pose from a site frame and offsets: ``p = p_site + R_site t``, ``R = R_site r``.

    Args:
        p_site: ``(..., S, 3)`` site positions (metres); r_site: ``(..., S, 3, 3)`` site frames.
        t: ``(..., S, 3)`` translational offsets in the site frame (broadcast, e.g. ``(S, 3)``).
        r: ``(..., S, 3, 3)`` rotational offsets (broadcast).
    Returns:
        positions ``(..., S, 3)``, rotations ``(..., S, 3, 3)``.
    """
    t = t.to(dtype=p_site.dtype, device=p_site.device)
    r = r.to(dtype=r_site.dtype, device=r_site.device)
    return p_site + (r_site @ t[..., None])[..., 0], r_site @ r


def remove_offsets(p: torch.Tensor, rot: torch.Tensor, p_site: torch.Tensor, r_site: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`apply_offsets` (supplement Eq. 4): ``t = R_site^T (p - p_site)``,
    ``r = R_site^T R``. Shapes as in :func:`apply_offsets`; returns ``(t, r)``."""
    rt = r_site.transpose(-1, -2)
    return (rt @ (p - p_site)[..., None])[..., 0], rt @ rot


def estimate_subject_offsets(p_meas: torch.Tensor, r_meas: torch.Tensor, p_site: torch.Tensor,
                             r_site: torch.Tensor, mask: torch.Tensor | None = None,
                             subject: str = "", names: tuple[str, ...] = SENSOR_NAMES,
                             vertex_ids=None) -> SubjectOffsets:
    """Calibrate offsets from a calibration sequence (supplement Sec. 1 and 2.2).

    Args:
        p_meas, r_meas: ``(T, S, 3)``, ``(T, S, 3, 3)`` measured sensor poses.
        p_site, r_site: ``(T, S, 3)``, ``(T, S, 3, 3)`` virtual site frames of the GT-fitted mesh.
        mask: ``(T, S)`` bool, frames used per sensor (default all); each sensor needs >= 2 frames.
            Values under a False mask are ignored (they may be NaN).
        names: sensor names of the S axis; vertex_ids: ``(S,)`` sites (default the SMPL-H reference).
    Returns:
        :class:`SubjectOffsets` with ``means`` = mean t(t), ``covs`` = covariance of t(t) (divided by
        the frame count, ddof 0), ``r`` = chordal rotation average of R(t).
    """
    t_all, r_all = remove_offsets(p_meas, r_meas, p_site, r_site)
    if mask is None:
        mask = torch.ones(t_all.shape[:-1], dtype=torch.bool, device=t_all.device)
    mask = mask.to(torch.bool)
    # 0 * NaN = NaN: readings under a False mask must not reach the sums
    t_all = torch.where(mask[..., None], t_all, torch.zeros_like(t_all))
    r_all = torch.where(mask[..., None, None], r_all, torch.zeros_like(r_all))
    w = mask.to(t_all.dtype)  # (T, S)
    n = w.sum(0)
    if bool((n < 2).any()):
        raise InputError(f"estimate_subject_offsets: sensors "
                         f"{[names[i] for i in torch.nonzero(n < 2).flatten().tolist()]} have fewer "
                         f"than 2 valid frames")
    mean = (t_all * w[..., None]).sum(0) / n[:, None]
    d = (t_all - mean) * w[..., None]
    cov = torch.einsum("tsi,tsj->sij", d, d) / n[:, None, None]
    r_mean = rotation_average(r_all.transpose(0, 1), w.transpose(0, 1))
    if vertex_ids is None:
        vertex_ids = [SMPLH_SITE_VERTEX_IDS[nm] for nm in names]
    return SubjectOffsets(mean.double(), cov.double(), r_mean.double(),
                          torch.as_tensor(list(vertex_ids), dtype=torch.long), subject, tuple(names))


def _cov_sqrt(cov: torch.Tensor) -> torch.Tensor:
    """A with A A^T = cov for symmetric PSD ``(..., 3, 3)`` (eigen-decomposition; works when singular)."""
    evals, evecs = torch.linalg.eigh(0.5 * (cov + cov.transpose(-1, -2)))
    return evecs * evals.clamp_min(0).sqrt()[..., None, :]


def sample_translations(offsets: SubjectOffsets, generator: torch.Generator | None = None,
                        per: str = "sequence", shape: tuple[int, ...] = (),
                        dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Draw translational offsets t_s ~ N(means_s, covs_s) (supplement 2.2).

    Args:
        offsets: the subject's offsets (S sensors).
        generator: torch CPU generator for reproducibility (None = global RNG).
        per: 'frame' = an independent draw for every element of ``shape``; 'sequence' = the last
            entry of ``shape`` is the time axis and one draw per sequence is repeated over it (the
            reference ``offset_noise_level 0``). With ``shape == ()`` both give a single draw.
        shape: leading shape of the result, e.g. ``(B, T)``.
    Returns:
        ``(*shape, S, 3)`` metres, in the site frame, on the offsets' device.
    """
    if per not in ("sequence", "frame"):
        raise InputError(f"per must be 'sequence' or 'frame', got {per!r}")
    shape = tuple(int(s) for s in shape)
    draw_shape = shape[:-1] if (per == "sequence" and shape) else shape
    s = offsets.num_sensors
    z = torch.randn(draw_shape + (s, 3), generator=generator, dtype=torch.float64)
    a = _cov_sqrt(offsets.covs.detach().cpu().double())  # (S, 3, 3)
    t = offsets.means.detach().cpu().double() + (a @ z[..., None])[..., 0]
    if per == "sequence" and shape:
        t = t.unsqueeze(-3).expand(shape + (s, 3))
    return t.to(dtype=dtype, device=offsets.means.device).contiguous()


def random_subject_offsets(seed: int, subject: str | None = None,
                           names: tuple[str, ...] = SENSOR_NAMES) -> SubjectOffsets:
    """Plausible synthetic offsets for a made-up subject (deterministic in ``seed``).

    Per sensor, in the site frame (z = skin normal, pointing out of the body):

    * mean: normal part ``t_z ~ U(0.01, 0.03)`` m (sensor housing and strap on the skin), tangential
      parts ``t_x, t_y ~ N(0, 0.004)`` m clipped to +-0.01 m (placement error);
    * r: rotation about a uniformly random axis by an angle ``~ U(5, 15)`` degrees;
    * covs: ``Q diag(sigma^2) Q^T`` with ``sigma_i ~ U(0.003, 0.008)`` m and Q a uniformly random
      rotation (anisotropic strap slip);
    * vertex_ids: the SMPL-H reference ids (as in EM-POSE files).
    """
    rng = np.random.default_rng(seed)
    s = len(names)
    means = np.empty((s, 3))
    means[:, :2] = np.clip(rng.normal(0.0, 0.004, (s, 2)), -0.01, 0.01)
    means[:, 2] = rng.uniform(0.01, 0.03, s)
    axes = rng.normal(size=(s, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ang = np.deg2rad(rng.uniform(5.0, 15.0, s))
    r = axis_angle_to_matrix(torch.as_tensor(axes * ang[:, None]))
    sig = rng.uniform(0.003, 0.008, (s, 3))
    q = quaternion_to_matrix(torch.as_tensor(rng.normal(size=(s, 4))))  # normalised Gaussian = uniform
    covs = q @ torch.diag_embed(torch.as_tensor(sig ** 2)) @ q.transpose(-1, -2)
    covs = 0.5 * (covs + covs.transpose(-1, -2))
    ids = torch.as_tensor([SMPLH_SITE_VERTEX_IDS[n] for n in names], dtype=torch.long)
    return SubjectOffsets(torch.as_tensor(means), covs, r, ids,
                          subject if subject is not None else f"synthetic_{seed}", tuple(names))

