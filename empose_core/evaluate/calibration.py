"""Subject calibration: the offsets O_p = {t_s, r_s} of every sensor from a calibration sequence.

Supplement Sec. 1 and 2.2, reference-spec 1.2 ("How O_p is computed"). For each sensor s, with the
site frame ``(R~(t), p~(t))`` of the ground-truth body (:class:`~empose_core.sensors.virtual.VirtualSensors`,
no offsets) and the measured pose ``(R_meas(t), p_meas(t))`` of every valid frame t:

    t(t) = R~(t)^T (p_meas(t) - p~(t))        translational offset in the site frame (metres)
    R(t) = R~(t)^T R_meas(t)                  rotational offset (R_meas = R~ r)

``t`` = the mean of t(t) (Eq. 1), ``r`` = the chordal rotation average of R(t), i.e.
``U diag(1, 1, sign det(U V^T)) V^T`` from ``U S V^T = SVD(sum_t R(t))`` (Eq. 2-3), and ``covs`` =
the covariance of t(t) (ddof 0; the Gaussian used for offset augmentation, supplement 2.2). The
per-frame maths is :func:`empose_core.sensors.offsets.estimate_subject_offsets`; this module adds
the checks, the optional outlier rejection, the residual statistics and the picture.

Decisions (also in ``docs/calibration.md``):

* Frames: only masked-in (valid) frames of a sensor are used; each sensor needs at least
  ``min_frames`` (default :data:`DEFAULT_MIN_FRAMES` = 30, one second of the ~30 Hz real files).
* Outlier rejection (off unless ``outlier_mad`` is given): one pass per sensor over its valid
  frames. The position residual ``e_p(t) = ||t(t) - median_t t(t)||`` (component-wise median) and
  the rotation residual ``e_r(t) = angle(R(t), rotation average of all valid R(t))`` are computed;
  a frame is rejected if either exceeds ``median(e) + k * 1.4826 * MAD(e)`` with
  ``MAD(e) = median |e - median(e)|`` floored at 1e-6 m / 1e-6 rad (so exact synthetic data keeps all
  frames). ``k = 3.5`` is the usual choice (Iglewicz and Hoaglin). The offsets, the covariance and
  the statistics use the inliers only.
* Plausibility (body model vs. sequence): a real sensor sits on the skin, a few centimetres from
  its site. If the median ``||t(t)||`` of any sensor exceeds ``max_offset`` (default
  :data:`DEFAULT_MAX_OFFSET` = 0.10 m), the body model's sites cannot be where the sequence's
  ground truth was fitted (another body model or topology), and :class:`InputError` is raised.
* Residual statistics per sensor: ``pos_std_mm`` = ``sqrt(trace(cov))`` (the RMS 3D distance of
  t(t) from its mean), the per-axis standard deviations (site frame x, y, z), and the rotation
  spread ``rot_rms_deg`` / ``rot_p95_deg`` / ``rot_max_deg`` of ``angle(R(t), r)``.

Frames and units: positions in metres in the world frame of the sequence (the SMPL frame: y up,
facing +z, +x = the subject's left), offsets in the site frame (z = the skin normal), radians inside,
millimetres and degrees only in the reported statistics.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch

from empose_core.errors import InputError
from empose_core.geometry import rotation_average
from empose_core.rotations import geodesic_angle
from empose_core.sensors.offsets import SubjectOffsets, estimate_subject_offsets, remove_offsets
from empose_core.sensors.sets import SENSOR_NAMES

if TYPE_CHECKING:
    from empose_core.bodymodel import BodyModel
    from empose_core.data.empose_format import EmposeSequence

__all__ = [
    "DEFAULT_MIN_FRAMES", "DEFAULT_MAX_OFFSET", "MAD_SCALE", "SensorCalibrationStats",
    "CalibrationResult", "mad_inliers", "calibrate_offsets", "calibrate_sequence", "parse_frame_range",
    "plot_calibration",
]

#: Fewest valid (inlier) frames a sensor needs.
DEFAULT_MIN_FRAMES = 30
#: Largest plausible median distance (m) of a sensor from its site; more means a body-model mismatch.
DEFAULT_MAX_OFFSET = 0.10
#: MAD -> standard deviation of a Gaussian.
MAD_SCALE = 1.4826
_MAD_FLOOR_POS = 1e-6  # m
_MAD_FLOOR_ROT = 1e-6  # rad


@dataclass(frozen=True)
class SensorCalibrationStats:
    """Calibration report of one sensor (millimetres and degrees).

    Attributes:
        name: sensor name.
        frames_valid: masked-in frames in the calibrated range.
        frames_used: frames left after outlier rejection (= ``frames_valid`` without rejection).
        offset_mm: ``||t||``, the distance of the sensor from its site.
        offset_deg: rotation angle of ``r``.
        pos_std_mm: ``sqrt(trace(cov))``, RMS distance of t(t) from t.
        pos_axis_std_mm: standard deviation of t(t) along the site-frame x, y, z axes.
        rot_rms_deg, rot_p95_deg, rot_max_deg: RMS, 95th percentile and maximum of ``angle(R(t), r)``.
        stored_dpos_mm, stored_drot_deg: difference to the offsets stored in the sequence file
            (``||t - offset_means||``, ``angle(r, offset_r)``), None when not compared.
    """

    name: str
    frames_valid: int
    frames_used: int
    offset_mm: float
    offset_deg: float
    pos_std_mm: float
    pos_axis_std_mm: tuple[float, float, float]
    rot_rms_deg: float
    rot_p95_deg: float
    rot_max_deg: float
    stored_dpos_mm: float | None = None
    stored_drot_deg: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["pos_axis_std_mm"] = list(self.pos_axis_std_mm)
        return d


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Offsets and their report.

    Attributes:
        offsets: the calibrated :class:`SubjectOffsets` (float64).
        sensors: one :class:`SensorCalibrationStats` per sensor, in offsets order.
        used: ``(T, S)`` bool, the frames that went into the estimate (valid and inlier).
        valid: ``(T, S)`` bool, the masked-in frames (before outlier rejection).
        residual_pos_mm: ``(T, S)`` float64, ``||t(t) - t||`` in mm (0 where not valid).
        residual_rot_deg: ``(T, S)`` float64, ``angle(R(t), r)`` in degrees (0 where not valid).
        outlier_mad: the rejection threshold k (None = no rejection).
        frames: ``(start, stop)`` of the calibrated range in the sequence (None = all frames / not
            from a sequence).
        source: the sequence file, if any.
    """

    offsets: SubjectOffsets
    sensors: tuple[SensorCalibrationStats, ...]
    used: torch.Tensor
    valid: torch.Tensor
    residual_pos_mm: torch.Tensor
    residual_rot_deg: torch.Tensor
    outlier_mad: float | None = None
    frames: tuple[int, int] | None = None
    source: Path | None = None

    @property
    def subject(self) -> str:
        return self.offsets.subject

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (offsets in metres and as 3x3 lists, statistics in mm / degrees)."""
        o = self.offsets
        return {
            "subject": o.subject,
            "source": None if self.source is None else str(self.source),
            "frames": None if self.frames is None else list(self.frames),
            "outlier_mad": self.outlier_mad,
            "sensors": [
                {**s.to_dict(), "mean_m": o.means[i].tolist(), "cov_m2": o.covs[i].tolist(),
                 "r": o.r[i].tolist(), "vertex_id": int(o.vertex_ids[i])}
                for i, s in enumerate(self.sensors)],
        }

    def format_table(self) -> str:
        """A plain-text table, one row per sensor."""
        compared = any(s.stored_dpos_mm is not None for s in self.sensors)
        head = (f"{'sensor':<18} {'frames':>11} {'|t| mm':>7} {'r deg':>6} {'pos std mm':>10} "
                f"{'std x/y/z mm':>16} {'rot rms':>7} {'rot p95':>7} {'rot max':>7}")
        if compared:
            head += f" {'vs file mm':>10} {'vs file deg':>11}"
        lines = [head, "-" * len(head)]
        for s in self.sensors:
            ax = "/".join(f"{v:.1f}" for v in s.pos_axis_std_mm)
            row = (f"{s.name:<18} {s.frames_used:>5}/{s.frames_valid:<5} {s.offset_mm:>7.1f} "
                   f"{s.offset_deg:>6.1f} {s.pos_std_mm:>10.2f} {ax:>16} {s.rot_rms_deg:>7.2f} "
                   f"{s.rot_p95_deg:>7.2f} {s.rot_max_deg:>7.2f}")
            if compared:
                dp = "-" if s.stored_dpos_mm is None else f"{s.stored_dpos_mm:.2f}"
                dr = "-" if s.stored_drot_deg is None else f"{s.stored_drot_deg:.2f}"
                row += f" {dp:>10} {dr:>11}"
            lines.append(row)
        rng = "all frames" if self.frames is None else f"frames {self.frames[0]}:{self.frames[1]}"
        rej = "no outlier rejection" if self.outlier_mad is None else f"MAD outlier rejection k={self.outlier_mad:g}"
        lines.append(f"subject {self.subject or '?'}: {rng}, {rej}; frames = used/valid, "
                     f"rot = angle(R(t), r) in degrees")
        return "\n".join(lines)


def _robust_threshold(e: torch.Tensor, k: float, floor: float) -> torch.Tensor:
    """``median + k * 1.4826 * max(MAD, floor)`` of a 1-D tensor."""
    med = e.median()
    mad = (e - med).abs().median().clamp_min(floor)
    return med + k * MAD_SCALE * mad


def mad_inliers(t_frames: torch.Tensor, r_frames: torch.Tensor, mask: torch.Tensor, k: float) -> torch.Tensor:
    """Median-absolute-deviation outlier rejection of per-frame offsets (one pass, per sensor).

    Args:
        t_frames: ``(T, S, 3)`` per-frame translational offsets t(t) (metres).
        r_frames: ``(T, S, 3, 3)`` per-frame rotational offsets R(t).
        mask: ``(T, S)`` bool, the valid frames.
        k: threshold in robust standard deviations (> 0; 3.5 is usual).
    Returns:
        ``(T, S)`` bool, valid frames that are inliers in both position and rotation (see the module
        docstring for the residuals).
    """
    if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 0):
        raise InputError(f"outlier_mad: must be a positive number of robust standard deviations, got {k!r}")
    keep = mask.clone()
    r_avg = rotation_average(r_frames.transpose(0, 1), mask.transpose(0, 1).to(r_frames.dtype))  # (S, 3, 3)
    for s in range(mask.shape[1]):
        idx = torch.nonzero(mask[:, s]).flatten()
        if idx.numel() == 0:
            continue
        ts = t_frames[idx, s]
        e_p = (ts - ts.median(dim=0).values).norm(dim=-1)
        e_r = geodesic_angle(r_frames[idx, s], r_avg[s].expand_as(r_frames[idx, s]))
        bad = (e_p > _robust_threshold(e_p, k, _MAD_FLOOR_POS)) | (e_r > _robust_threshold(e_r, k, _MAD_FLOOR_ROT))
        keep[idx[bad], s] = False
    return keep


def _check_tensor(x: Any, name: str, shape_tail: tuple[int, ...]) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 2 + len(shape_tail) or tuple(x.shape[2:]) != shape_tail:
        want = ", ".join(["T", "S", *map(str, shape_tail)])
        raise InputError(f"{name}: has shape {tuple(x.shape)}, expected ({want})")
    return x.to(torch.float64)


def calibrate_offsets(p_meas: torch.Tensor, r_meas: torch.Tensor, p_site: torch.Tensor, r_site: torch.Tensor,
                      mask: torch.Tensor | None = None, *, names: Sequence[str] = SENSOR_NAMES,
                      vertex_ids: Sequence[int] | torch.Tensor | None = None, subject: str = "",
                      min_frames: int = DEFAULT_MIN_FRAMES, outlier_mad: float | None = None,
                      max_offset: float | None = DEFAULT_MAX_OFFSET,
                      stored: SubjectOffsets | None = None) -> CalibrationResult:
    """Calibrate sensor offsets from measured poses and the GT body's site frames (supplement Sec. 1).

    Args:
        p_meas: ``(T, S, 3)`` measured sensor positions (metres, world frame).
        r_meas: ``(T, S, 3, 3)`` measured sensor rotations (columns = sensor axes in world).
        p_site: ``(T, S, 3)`` site positions of the ground-truth body (no offsets).
        r_site: ``(T, S, 3, 3)`` site frames of the ground-truth body.
        mask: ``(T, S)`` bool, valid readings (default all). Values under a False mask are ignored
            (NaN allowed there); NaN/inf under a True mask raise InputError.
        names: the S sensor names; vertex_ids: ``(S,)`` the site vertices (default: the SMPL-H
            reference ids); subject: the subject id stored in the result.
        min_frames: fewest used frames per sensor (>= 2).
        outlier_mad: MAD rejection threshold k (None = keep every valid frame); see :func:`mad_inliers`.
        max_offset: largest plausible median ``||t(t)||`` (m); None disables the check.
        stored: offsets to compare with (e.g. those stored in the sequence file), or None.
    Returns:
        :class:`CalibrationResult` (the offsets are float64).
    Raises:
        InputError: shapes, NaN/inf in valid readings, fewer than ``min_frames`` frames for a sensor,
            an implausible offset (body model does not match the sequence).
    """
    p_meas = _check_tensor(p_meas, "p_meas", (3,))
    r_meas = _check_tensor(r_meas, "r_meas", (3, 3))
    p_site = _check_tensor(p_site, "p_site", (3,))
    r_site = _check_tensor(r_site, "r_site", (3, 3))
    t_len, s = p_meas.shape[:2]
    for name, x in (("r_meas", r_meas), ("p_site", p_site), ("r_site", r_site)):
        if tuple(x.shape[:2]) != (t_len, s):
            raise InputError(f"{name}: has {tuple(x.shape[:2])} frames x sensors, p_meas has {(t_len, s)}")
    names = tuple(names)
    if len(names) != s:
        raise InputError(f"names: {len(names)} names for {s} sensors")
    if mask is None:
        mask = torch.ones(t_len, s, dtype=torch.bool)
    if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != (t_len, s):
        raise InputError(f"mask: expected a bool tensor of shape {(t_len, s)}, got "
                         f"{tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__}")
    mask = mask.to(torch.bool)
    if not isinstance(min_frames, int) or isinstance(min_frames, bool) or min_frames < 2:
        raise InputError(f"min_frames: must be an integer >= 2, got {min_frames!r}")
    for name, x in (("p_meas", p_meas), ("r_meas", r_meas)):
        finite = torch.isfinite(x.reshape(t_len, s, -1)).all(-1)
        bad = mask & ~finite
        if bool(bad.any()):
            f0, s0 = (int(v) for v in torch.nonzero(bad)[0])
            raise InputError(f"{name}: {int(bad.sum())} valid readings contain NaN/inf (first: frame {f0}, "
                             f"sensor '{names[s0]}')")
    for name, x in (("p_site", p_site), ("r_site", r_site)):
        if not bool(torch.isfinite(x).all()):
            raise InputError(f"{name}: the ground-truth site frames contain NaN/inf")
    # zero-fill the invalid readings so that 0-weighted NaN cannot leak into sums
    keep3 = mask[..., None]
    p_meas = torch.where(keep3, p_meas, torch.zeros_like(p_meas))
    r_meas = torch.where(keep3[..., None], r_meas, torch.zeros_like(r_meas))

    n_valid = mask.sum(0)
    few = [f"'{names[i]}' ({int(n_valid[i])})" for i in range(s) if int(n_valid[i]) < min_frames]
    if few:
        raise InputError(f"too few valid frames for sensor(s) {', '.join(few)}: each needs at least "
                         f"{min_frames} (min_frames)")
    t_frames, r_frames = remove_offsets(p_meas, r_meas, p_site, r_site)
    if max_offset is not None:
        for i in range(s):
            d = t_frames[mask[:, i], i].norm(dim=-1).median()
            if float(d) > max_offset:
                raise InputError(
                    f"sensor '{names[i]}' is {1000 * float(d):.0f} mm from its site on the body model "
                    f"(median over frames; at most {1000 * max_offset:.0f} mm is plausible): the body "
                    f"model does not match the sequence's ground truth (wrong body model?)")
    used = mask if outlier_mad is None else mad_inliers(t_frames, r_frames, mask, outlier_mad)
    n_used = used.sum(0)
    few = [f"'{names[i]}' ({int(n_used[i])})" for i in range(s) if int(n_used[i]) < min_frames]
    if few:
        raise InputError(f"too few frames left after outlier rejection (outlier_mad={outlier_mad}) for "
                         f"sensor(s) {', '.join(few)}: each needs at least {min_frames} (min_frames)")
    if vertex_ids is not None:
        vertex_ids = [int(v) for v in (vertex_ids.tolist() if isinstance(vertex_ids, torch.Tensor) else vertex_ids)]
        if len(vertex_ids) != s:
            raise InputError(f"vertex_ids: {len(vertex_ids)} ids for {s} sensors")
    offsets = estimate_subject_offsets(p_meas, r_meas, p_site, r_site, used, subject=subject, names=names,
                                       vertex_ids=vertex_ids)

    res_p = (t_frames - offsets.means[None]).norm(dim=-1)
    res_r = geodesic_angle(r_frames, offsets.r[None].expand_as(r_frames))
    res_p = torch.where(mask, res_p, torch.zeros_like(res_p)) * 1000.0
    res_r = torch.where(mask, res_r, torch.zeros_like(res_r)) * (180.0 / math.pi)
    r_angle = geodesic_angle(offsets.r, torch.eye(3, dtype=torch.float64).expand_as(offsets.r))
    if stored is not None:
        st = stored if stored.names == names else stored.select(names)
        st_dp = (offsets.means - st.means.double()).norm(dim=-1) * 1000.0
        st_dr = geodesic_angle(offsets.r, st.r.double()) * (180.0 / math.pi)
    stats = []
    for i in range(s):
        u = used[:, i]
        rr = res_r[u, i].numpy()
        stats.append(SensorCalibrationStats(
            name=names[i], frames_valid=int(n_valid[i]), frames_used=int(n_used[i]),
            offset_mm=1000.0 * float(offsets.means[i].norm()), offset_deg=math.degrees(float(r_angle[i])),
            pos_std_mm=1000.0 * math.sqrt(max(float(torch.diagonal(offsets.covs[i]).sum()), 0.0)),
            pos_axis_std_mm=tuple(1000.0 * math.sqrt(max(float(v), 0.0))
                                  for v in torch.diagonal(offsets.covs[i])),  # type: ignore[arg-type]
            rot_rms_deg=float(np.sqrt(np.mean(rr ** 2))), rot_p95_deg=float(np.percentile(rr, 95)),
            rot_max_deg=float(rr.max()),
            stored_dpos_mm=None if stored is None else float(st_dp[i]),
            stored_drot_deg=None if stored is None else float(st_dr[i])))
    return CalibrationResult(offsets, tuple(stats), used, mask, res_p, res_r, outlier_mad)


def parse_frame_range(text: str | None, num_frames: int, what: str = "--frames") -> tuple[int, int]:
    """Parse ``'a:b'`` (``a:``, ``:b``, ``:`` allowed; Python slice semantics, negatives count from
    the end) into ``(start, stop)`` with ``0 <= start < stop <= num_frames``; InputError otherwise."""
    if text is None:
        return 0, num_frames
    parts = str(text).split(":")
    if len(parts) != 2:
        raise InputError(f"{what} {text!r}: expected START:STOP (e.g. 0:600, 100:, :-30)")
    try:
        a = int(parts[0]) if parts[0].strip() else None
        b = int(parts[1]) if parts[1].strip() else None
    except ValueError:
        raise InputError(f"{what} {text!r}: START and STOP must be integers") from None
    start, stop, _ = slice(a, b).indices(num_frames)
    if stop <= start:
        raise InputError(f"{what} {text!r}: selects no frames of a sequence with {num_frames} frames")
    return start, stop


def calibrate_sequence(seq: "EmposeSequence", body_model: "BodyModel", *, frames: tuple[int, int] | None = None,
                       subject: str | None = None, force: bool = False, min_frames: int = DEFAULT_MIN_FRAMES,
                       outlier_mad: float | None = None, max_offset: float | None = DEFAULT_MAX_OFFSET,
                       site_method: str = "auto", compare_stored: bool = True) -> CalibrationResult:
    """Calibrate a subject's 12 sensors from an EM-POSE-format calibration sequence.

    The site frames come from ``VirtualSensors(body_model, '12')`` on the sequence's ground truth
    (``smpl_poses`` (F, 66) as 22 joints, ``smpl_shape`` (10,), ``smpl_trans`` (F, 3)), computed in
    float64; ``vertex_ids`` of the result are that model's site vertices.

    Args:
        seq: the calibration sequence (:func:`~empose_core.data.empose_format.read_sequence`).
        body_model: the body model the ground truth was fitted with (>= 10 shape components).
        frames: ``(start, stop)`` range of frames to use (default all).
        subject: expected subject id; if given and different from ``seq.subject``, InputError unless
            ``force`` (then the result carries ``subject``).
        min_frames, outlier_mad, max_offset: see :func:`calibrate_offsets`.
        site_method: passed to :class:`~empose_core.sensors.virtual.VirtualSensors`.
        compare_stored: report the difference to the offsets stored in the sequence file.
    Returns:
        :class:`CalibrationResult` with ``frames`` and ``source`` set.
    """
    from empose_core.bodymodel import BodyModel
    from empose_core.sensors.virtual import VirtualSensors

    label = str(seq.path) if seq.path is not None else repr(seq.id)
    if subject is not None and subject != seq.subject:
        if not force:
            raise InputError(f"{label}: the sequence is of subject '{seq.subject}', not '{subject}' "
                             f"(--subject); pass --force to calibrate it as '{subject}' anyway")
    subject = subject if subject is not None else seq.subject
    if body_model.num_betas < seq.smpl_shape.shape[0]:
        raise InputError(f"{label}: the sequence has {seq.smpl_shape.shape[0]} betas, the body model "
                         f"'{body_model.data.name}' uses {body_model.num_betas}")
    if body_model.num_joints < 22:
        raise InputError(f"{label}: the body model '{body_model.data.name}' has {body_model.num_joints} "
                         f"joints, the sequence's poses need 22")
    start, stop = (0, seq.num_frames) if frames is None else frames
    if not (0 <= start < stop <= seq.num_frames):
        raise InputError(f"{label}: frames {start}:{stop} out of range for {seq.num_frames} frames")
    bm = body_model
    if bm.dtype != torch.float64:
        bm = BodyModel(bm.data, num_betas=bm.num_betas, dtype=torch.float64)
    vs = VirtualSensors(bm, "12", site_method=site_method)
    sl = slice(start, stop)
    pose = seq.smpl_poses[sl].double().reshape(-1, 22, 3)
    k = bm.num_betas
    betas = torch.zeros(k, dtype=torch.float64)
    betas[:seq.smpl_shape.shape[0]] = seq.smpl_shape.double()
    with torch.no_grad():
        p_site, r_site = vs(pose, betas, seq.smpl_trans[sl].double())
    try:
        res = calibrate_offsets(seq.sensor_pos[sl].double(), seq.sensor_oris[sl].double(), p_site, r_site,
                                seq.sensor_masks[sl], names=vs.names, vertex_ids=vs.sites.vertex_ids,
                                subject=subject, min_frames=min_frames, outlier_mad=outlier_mad,
                                max_offset=max_offset, stored=seq.offsets() if compare_stored else None)
    except InputError as e:
        raise InputError(f"{label}: {e}") from None
    return CalibrationResult(res.offsets, res.sensors, res.used, res.valid, res.residual_pos_mm,
                             res.residual_rot_deg, res.outlier_mad, (start, stop), seq.path)


def plot_calibration(result: CalibrationResult, path: str | os.PathLike) -> Path:
    """Per-sensor box plots of the residuals ``||t(t) - t||`` (mm) and ``angle(R(t), r)`` (deg) over
    the used frames, written as PNG (headless Agg canvas; no pyplot state). Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    p = Path(path)
    names = [s.name for s in result.sensors]
    pos = [result.residual_pos_mm[result.used[:, i], i].numpy() for i in range(len(names))]
    rot = [result.residual_rot_deg[result.used[:, i], i].numpy() for i in range(len(names))]
    fig = Figure(figsize=(10, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, data, label in ((axes[0], pos, "||t(t) - t|| [mm]"), (axes[1], rot, "angle(R(t), r) [deg]")):
        ax.boxplot(data, showfliers=True, flierprops=dict(markersize=2))
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    axes[1].set_xticks(range(1, len(names) + 1), names, rotation=40, ha="right")
    title = f"calibration residuals, subject {result.subject or '?'}"
    if result.source is not None:
        title += f" ({Path(result.source).name})"
    fig.suptitle(title)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    return p
