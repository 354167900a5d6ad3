"""Running estimators over EM-POSE-format sequences: the ``paper`` and ``deploy`` evaluation protocols.

Both protocols read a data folder in the EM-POSE layout (:class:`~empose_core.data.empose_format.EmposeDataset`:
the real data or ``empose simulate`` output), run a model over every sequence and score it with
:func:`~empose_core.evaluate.metrics.pose_metrics` on the frame splits ``all``, ``avail`` and ``miss``
(supplement Table 10). Frames: SMPL (y up, facing +z, +x = the subject's left); metres, radians.

``paper`` (reproduces ``scripts/evaluate_real.py`` of the reference, reference-spec 7.2)
    * every sequence is normalised **once as a whole** with the paper normalisation: sensor positions
      ``R0^T (p(t) - trans(t))``, rotations ``R0^T R(t)`` with the GT translation ``trans(t)`` and the GT
      root orientation ``R0`` of the sequence's first frame; the GT root becomes ``R0^T R_root(t)`` and
      the GT translation 0 (``pelvis_aware=True`` uses the pelvis-aware sensor formula instead, not
      the reference);
    * LGD models (``lgd_rnn``, ``lgd``) run in ``chunk`` = 256-frame chunks with the recurrent state
      carried over (a fresh state only for chunk 0, the reference's ``is_new_sequence``); the
      baselines (``birnn``, ``resnet``) get the whole sequence at once, as in the reference;
    * the shape predicted for the **first frame of the first chunk** is used for the metrics of the
      whole sequence (each later chunk was still fitted with its own shape);
    * the model is given the subject's offsets from the sequence file (``offset_t = offset_means``,
      ``offset_r = offset_r``);
    * default split ``avail``: frames in which any of the **12** sensors of the file is missing are
      excluded, also for 6-sensor models, as in the reference.

``deploy`` (the live configuration)
    * causal, sensor-only normalisation (:func:`~empose_core.sensors.normalisation.deploy_normalise`:
      back-sensor origin, heading about +y; applied to the whole sequence at once, which equals the
      frame-by-frame streaming result because it is causal), no ground truth at the input;
    * every model kind runs in ``chunk``-frame chunks with its state carried over, except a
      bidirectional model (a BiRNN, or a two-stage model with a BiRNN joint mapper: not causal,
      cannot run live), which gets the whole sequence (a warning says so);
    * the metrics use each frame's **own predicted shape** (for models with ``average_shape`` that
      is the mean over the frame's chunk, exactly what the model outputs for that frame);
    * the predicted root orientation (in the deploy frame) is compared against the GT root mapped
      into the same deploy frame (:func:`~empose_core.sensors.normalisation.deploy_normalise_targets`:
      ``H(t)^T R_root(t)``); FK with translation 0 on both sides, as in the reference;
    * default split ``all``; ``avail``/``miss`` look at the **model's** sensors only.

Decisions (documented in docs/evaluation.md):

* Frames without a deploy reference frame (before the back sensor's first valid reading, where the
  model outputs are undefined) are left out of every split and counted in ``no_reference_frames``;
  the paper protocol has none. So ``all = avail + miss`` always holds.
* Sensors that are invalid in every frame of every sequence (the data set lacks them, e.g.
  ``empose simulate --sensors 6``) are left out of the split masks; a model that needs such a
  sensor is refused with an :class:`InputError`.
* Jitter uses the file's ``fps`` (files written by empose store it), else the real data's estimate
  :data:`~empose_core.data.empose_format.REAL_DATA_FPS_ESTIMATE` (30 Hz), unless ``fps`` is given.
* The metrics use the model's own body model (``estimator.body_model``) for both sides' FK.
* A model trained with the other normalisation runs anyway, with a warning.
* ``batch=True`` (default) runs chunk k of all sequences as one batch (padding the shorter last
  chunks with invalid frames, which the models ignore); the results equal the sequence-by-sequence
  run (``batch=False``) to float32 rounding (tested). A bidirectional model always runs one
  sequence at a time (padding would leak into its backward direction), and so does any estimator
  kind outside :data:`BATCH_INDEPENDENT_KINDS`.
* Any object with the :class:`~empose_core.models.estimator.Estimator` interface (``cfg.kind``,
  ``cfg.sensors``, ``cfg.normalisation``, ``active``, ``body_model``, ``num_parameters``,
  ``forward(batch, state)``) can be evaluated with :func:`evaluate_model`. :func:`load_model` (and so
  ``empose eval --model``) also knows the built-in optimisation baselines :data:`OPTIMISATION_MODELS`
  (``lbfgs_6``, ``lbfgs_12``), built with the normalisation of the protocol they are evaluated under.
* ``frame_stride`` N > 1: the metrics use only every N-th frame (frame index ``f % N == 0``) of each
  sequence. Kinds in :data:`STRIDED_KINDS` (the optimisation baseline) are *run* only on those
  frames, as a sequence of their own (each computed frame warm-started from the previous computed
  one; chunk boundaries at the same original frames); every other kind runs on all frames as
  usual and only its metrics are subsampled. Jitter needs consecutive frames and is not computed
  with a stride. ``max_frames``: each sequence is cut to its first frames before anything runs.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from empose_core.data.empose_format import (CLEAN_SUFFIX, HOLD_OUT_DIR, NUM_SENSORS, REAL_DATA_FPS_ESTIMATE,
                                            EmposeDataset, EmposeSequence, read_offsets)
from empose_core.data.windows import chunk_ranges
from empose_core.errors import DataFileError, InputError, ModelFileError
from empose_core.evaluate.metrics import (MPJAE_JOINT_NAMES, MPJPE_JOINT_NAMES, SPLITS, PoseErrors,
                                          concatenate_errors, frame_split_mask, pose_metrics, summarise)
from empose_core.evaluate.tables import MetricsTable, MetricSummary
from empose_core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from empose_core.sensors.normalisation import (deploy_normalise, deploy_normalise_targets, paper_normalise_sensors,
                                               paper_normalise_smpl, sensor_names_root_index)
from empose_core.sensors.offsets import SubjectOffsets
from empose_core.sensors.sets import SENSOR_SET_12

__all__ = [
    "PROTOCOLS", "DEFAULT_SPLIT", "DEFAULT_CHUNK", "BATCH_INDEPENDENT_KINDS", "sensor_columns", "load_sequences", "present_sensors",
    "check_model_sensors", "PreparedSequence", "prepare_sequence", "is_chunked", "predict",
    "SequenceEvaluation", "ModelEvaluation", "evaluate_model", "load_model", "model_label",
    "load_offsets_override", "evaluate", "OPTIMISATION_MODELS", "STRIDED_KINDS", "stride_mask", "computes_strided",
]

PROTOCOLS: tuple[str, ...] = ("paper", "deploy")
#: The split each protocol reports by default (paper: the reference's filter; deploy: every frame).
DEFAULT_SPLIT: dict[str, str] = {"paper": "avail", "deploy": "all"}
#: Chunk length of the reference (``evaluate_real.py``, hard-coded 256 frames).
DEFAULT_CHUNK = 256

_ROOT_INDEX = sensor_names_root_index(SENSOR_SET_12.names)

#: Built-in ``--model`` names of the optimisation baseline (per-frame LBFGS with the shipped pose
#: prior, ``empose_core.models.optimisation``) -> its sensor set. No checkpoint: it is built with the
#: default settings and the normalisation of the evaluation protocol.
OPTIMISATION_MODELS: dict[str, str] = {"lbfgs_6": "6", "lbfgs_12": "12"}
#: Kinds that compute only the evaluated frames under a ``frame_stride`` (per-frame fits, where the
#: cost is per computed frame); the other kinds always run on every frame.
STRIDED_KINDS: tuple[str, ...] = ("optimisation",)


def _check_count(value: Any, name: str, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{name}: must be a positive integer, got {value!r}")


def stride_mask(num_frames: int, frame_stride: int) -> torch.Tensor:
    """``(num_frames,)`` bool: the frames a ``frame_stride`` evaluates (index ``f % frame_stride == 0``)."""
    _check_count(frame_stride, "frame_stride")
    return torch.arange(num_frames) % frame_stride == 0


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise InputError(f"protocol: unknown protocol {protocol!r}, expected one of {list(PROTOCOLS)}")


# ------------------------------------------------------------------------------------------------
# data


def sensor_columns(path: str | os.PathLike) -> dict[str, int] | None:
    """Per-frame widths of the sensor arrays of a ``*_clean.npz``, read from the array headers only.

    Returns ``{"sensor_pos": 36, "sensor_oris": 108, "sensor_masks": 12}`` for a 12-sensor file
    (a key is missing when the member is absent or not at least 2-D), or None when the file is not a
    readable zip (the full reader then reports the problem).
    """
    out: dict[str, int] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            for key in ("sensor_pos", "sensor_oris", "sensor_masks"):
                if key + ".npy" not in names:
                    continue
                with zf.open(key + ".npy") as fh:
                    version = np.lib.format.read_magic(fh)
                    reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                              else np.lib.format.read_array_header_2_0)
                    shape = reader(fh)[0]
                if len(shape) >= 2:
                    out[key] = int(np.prod(shape[1:]))
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None
    return out


def _check_sensor_layout(paths: Sequence[Path], where: Path) -> None:
    """One sensor set per evaluation: mixed per-frame widths across the files are refused."""
    seen: dict[int, Path] = {}
    for p in paths:
        cols = sensor_columns(p)
        if not cols or "sensor_pos" not in cols:
            continue
        width = cols["sensor_pos"]
        seen.setdefault(width, p)
        if len(seen) > 1:
            (wa, pa), (wb, pb) = list(seen.items())[:2]
            raise DataFileError(
                f"{where}: sequences with different sensor sets: {pa.name} has sensor_pos with {wa} columns "
                f"({wa / 3:g} sensors) but {pb.name} has {wb} columns ({wb / 3:g} sensors); evaluate one sensor set at a "
                f"time (EM-POSE files hold all {NUM_SENSORS} sensors, missing ones masked invalid)")


def load_sequences(data: str | os.PathLike, cross_subject: bool = False,
                   nan_readings: str = "mask") -> list[EmposeSequence]:
    """Read every sequence of an EM-POSE-format folder for evaluation, in sorted file order.

    Args:
        data: the data folder (``$EM_DATA_REAL`` layout: ``<subject>_<action>_M_clean.npz`` files).
        cross_subject: read ``data/hold_out/`` (the hold-out subject) instead of the root folder.
        nan_readings: :func:`~empose_core.data.empose_format.read_sequence`'s policy for NaN/inf
            readings under a True mask: ``'mask'`` (default: treated as missing, with a warning) or
            ``'error'``.

    Returns:
        the sequences (:class:`EmposeSequence`, float32, 12 sensors).

    Raises:
        DataFileError: no folder, no ``*_clean.npz`` in it, files with different sensor sets, or
            a damaged file (the message names the file).
    """
    root = Path(data)
    if not root.is_dir():
        raise DataFileError(f"{root}: data folder does not exist or is not a folder")
    if cross_subject and not (root / HOLD_OUT_DIR).is_dir():
        raise DataFileError(f"{root}: no {HOLD_OUT_DIR}/ folder for the cross-subject evaluation "
                            f"(expected {root / HOLD_OUT_DIR}/<subject>_<action>_M{CLEAN_SUFFIX})")
    ds = EmposeDataset(root, hold_out="only" if cross_subject else False, nan_readings=nan_readings)
    _check_sensor_layout(ds.paths, root / HOLD_OUT_DIR if cross_subject else root)
    return list(ds)


def present_sensors(sequences: Sequence[EmposeSequence]) -> torch.Tensor:
    """``(12,)`` bool: sensors valid in at least one frame of at least one sequence."""
    if not sequences:
        raise InputError("sequences: nothing to evaluate")
    present = torch.zeros(NUM_SENSORS, dtype=torch.bool)
    for s in sequences:
        present |= s.sensor_masks.any(0)
    return present


def check_model_sensors(active: Sequence[int], present: torch.Tensor, label: str, where: str) -> None:
    """InputError when the data lacks (never has a valid reading of) a sensor the model needs."""
    lacking = [SENSOR_SET_12.names[i] for i in active if not bool(present[i])]
    if lacking:
        raise InputError(
            f"{where}: the data lacks sensor(s) {lacking} (invalid in every frame of every sequence), which "
            f"the {len(active)}-sensor model {label!r} needs; evaluate a model for the sensors the data has "
            f"({[SENSOR_SET_12.names[i] for i in range(NUM_SENSORS) if bool(present[i])]})")


# ------------------------------------------------------------------------------------------------
# normalisation


@dataclass(eq=False)
class PreparedSequence:
    """One sequence normalised for a protocol: model inputs and metric targets (float32, CPU).

    Attributes:
        id, subject, action, canonical_action: from the file name.
        positions: ``(F, 12, 3)`` normalised sensor positions (m), zero where ``mask`` is False.
        rotations: ``(F, 12, 3, 3)`` normalised sensor rotations.
        mask: ``(F, 12)`` bool, the file's validity AND a reference frame (deploy).
        sensor_mask: ``(F, 12)`` bool, the file's validity (NaN readings already masked): the splits.
        frame_valid: ``(F,)`` bool, frames with a normalisation reference (all True for ``paper``).
        gt_pose: ``(F, 66)`` GT axis-angle [root in the normalised frame | 21 body joints] (rad).
        gt_betas: ``(10,)`` GT shape.
        offset_t: ``(12, 3)`` the translational offsets given to the model (m, site frame).
        offset_r: ``(12, 3, 3)`` the rotational offsets given to the model.
        fps: frame rate for jitter (Hz).
        num_nan_readings: readings the reader masked because they were NaN/inf.
        protocol: 'paper' or 'deploy'.
    """

    id: str
    subject: str
    action: str
    canonical_action: str | None
    positions: torch.Tensor
    rotations: torch.Tensor
    mask: torch.Tensor
    sensor_mask: torch.Tensor
    frame_valid: torch.Tensor
    gt_pose: torch.Tensor
    gt_betas: torch.Tensor
    offset_t: torch.Tensor
    offset_r: torch.Tensor
    fps: float
    num_nan_readings: int
    protocol: str

    @property
    def num_frames(self) -> int:
        return int(self.gt_pose.shape[0])


def _frames_of(p: PreparedSequence, index: slice | torch.Tensor) -> PreparedSequence:
    """The same sequence restricted to ``index`` (a slice or index tensor over frames)."""
    return dataclasses.replace(p, positions=p.positions[index], rotations=p.rotations[index], mask=p.mask[index],
                               sensor_mask=p.sensor_mask[index], frame_valid=p.frame_valid[index],
                               gt_pose=p.gt_pose[index])


def load_offsets_override(path: str | os.PathLike) -> SubjectOffsets:
    """Read an ``--offsets`` file (``<subject>_offsets.npz``, all 12 sensors in the reference order)."""
    off = read_offsets(path)
    if tuple(off.names) != tuple(SENSOR_SET_12.names):
        raise InputError(f"--offsets {path}: holds sensors {list(off.names)}, expected the 12 sensors "
                         f"{list(SENSOR_SET_12.names)}")
    return off


def prepare_sequence(seq: EmposeSequence, protocol: str, offsets: SubjectOffsets | None = None,
                     force: bool = False, pelvis_aware: bool = False, body_model=None,
                     fps: float | None = None) -> PreparedSequence:
    """Normalise one sequence for ``protocol`` (module docstring) and pick the offsets.

    Args:
        seq: the sequence (12 sensors, world frame, metres).
        protocol: ``'paper'`` or ``'deploy'``.
        offsets: subject offsets to give the model instead of the sequence file's (``--offsets``).
        force: accept ``offsets`` of another subject than the sequence's.
        pelvis_aware: ``paper`` only: the pelvis-aware sensor normalisation (needs ``body_model``).
        body_model: for the rest pelvis J0(beta) (pelvis-aware paper; deploy's pelvis target, unused
            by the metrics). Default: J0 = 0.
        fps: jitter frame rate override (Hz).

    Raises:
        InputError: unknown protocol, ``offsets`` of another subject without ``force``.
    """
    _check_protocol(protocol)
    dt = torch.float64
    pos, rot, mask = seq.sensor_pos.to(dt), seq.sensor_oris.to(dt), seq.sensor_masks.clone()
    root, trans = seq.smpl_poses[:, :3].to(dt), seq.smpl_trans.to(dt)
    betas = seq.smpl_shape.to(torch.float32)
    j0 = torch.zeros(3, dtype=dt)
    if body_model is not None and (pelvis_aware or protocol == "deploy"):
        with torch.no_grad():
            rest = body_model.rest_joints(betas[None].to(device=body_model.device, dtype=body_model.dtype))
        j0 = rest[0, 0].to(device="cpu", dtype=dt)
    if protocol == "paper":
        if pelvis_aware and body_model is None:
            raise InputError("pelvis_aware: the pelvis-aware paper normalisation needs a body model for J0(beta)")
        p, r, m = paper_normalise_sensors(pos, rot, mask, root, trans, pelvis_aware=pelvis_aware,
                                          rest_pelvis=j0 if pelvis_aware else None)
        root_n, _ = paper_normalise_smpl(root, trans)
        frame_valid = torch.ones(seq.num_frames, dtype=torch.bool)
    else:
        p, r, m, frame = deploy_normalise(pos, rot, mask, root_index=_ROOT_INDEX)
        root_rot_n, _ = deploy_normalise_targets(axis_angle_to_matrix(root), trans + j0, frame)
        root_n = matrix_to_axis_angle(root_rot_n)
        frame_valid = frame.valid.clone()
    gt_pose = torch.cat([root_n, seq.smpl_poses[:, 3:].to(dt)], dim=-1)
    if offsets is not None:
        if offsets.subject != seq.subject and not force:
            raise InputError(f"--offsets: the offsets are of subject {offsets.subject!r} but sequence {seq.id} "
                             f"is of subject {seq.subject!r} (pass --force to use them anyway)")
        off_t, off_r = offsets.means.to(torch.float32), offsets.r.to(torch.float32)
    else:
        off_t, off_r = seq.offset_means.to(torch.float32), seq.offset_r.to(torch.float32)
    rate = float(fps) if fps is not None else (seq.fps if seq.fps is not None else REAL_DATA_FPS_ESTIMATE)
    return PreparedSequence(
        id=seq.id, subject=seq.subject, action=seq.action, canonical_action=seq.canonical_action,
        positions=p.to(torch.float32), rotations=r.to(torch.float32), mask=m, sensor_mask=seq.sensor_masks.clone(),
        frame_valid=frame_valid, gt_pose=gt_pose.to(torch.float32), gt_betas=betas,
        offset_t=off_t, offset_r=off_r, fps=rate, num_nan_readings=int(seq.num_nan_readings), protocol=protocol)


# ------------------------------------------------------------------------------------------------
# running a model


def _bidirectional(cfg) -> bool:
    return bool(getattr(cfg, "is_offline_only", False))


#: Kinds whose outputs for one sequence do not depend on the other sequences of a batch (so
#: batching equal chunk positions changes nothing); anything else (e.g. the optimisation baseline,
#: whose LBFGS shares one line search over a batch) runs one sequence at a time.
BATCH_INDEPENDENT_KINDS: tuple[str, ...] = ("lgd_rnn", "lgd", "birnn", "resnet", "two_stage", "denoised")


def _batchable(cfg) -> bool:
    return getattr(cfg, "kind", None) in BATCH_INDEPENDENT_KINDS and not _bidirectional(cfg)


def computes_strided(cfg, frame_stride: int) -> bool:
    """Whether a model of config ``cfg`` runs only on every ``frame_stride``-th frame (:data:`STRIDED_KINDS`)."""
    return frame_stride > 1 and getattr(cfg, "kind", None) in STRIDED_KINDS


def _strided_ranges(num_frames: int, frame_stride: int, chunk: int, chunked: bool) -> list[tuple[int, int]]:
    """Chunk ranges over the computed frames ``0, N, 2N, ...`` of a ``num_frames`` sequence: computed
    frame j (original frame ``j * N``) is in chunk ``j * N // chunk``, so the chunk boundaries fall at
    the same original frames as without a stride."""
    n_sub = math.ceil(num_frames / frame_stride)
    if not chunked:
        return [(0, n_sub)]
    bounds = sorted({min(n_sub, math.ceil(k * chunk / frame_stride)) for k in range(math.ceil(num_frames / chunk))}
                    | {n_sub})
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def is_chunked(cfg, protocol: str) -> bool:
    """Whether a model of config ``cfg`` runs in chunks under ``protocol`` (else whole sequences).

    ``paper``: LGD kinds only (the reference; so also not the optimisation baseline, which carries
    its warm start from frame to frame anyway); ``deploy``: every kind except a bidirectional one
    (``ModelConfig.is_offline_only``).
    """
    _check_protocol(protocol)
    if protocol == "paper":
        return bool(getattr(cfg, "is_lgd", False))
    return not _bidirectional(cfg)


def _state_select(state: Any, n: int) -> Any:
    """The first ``n`` sequences of a recurrent state (nn.LSTM layout: batch on dim 1)."""
    if state is None:
        return None
    if isinstance(state, torch.Tensor):
        return state if state.shape[1] == n else state[:, :n]
    if isinstance(state, (tuple, list)):
        return type(state)(_state_select(s, n) for s in state)
    raise InputError(f"cannot select sequences from a recurrent state of type {type(state).__name__}")


def _run_chunk(estimator, seqs: Sequence[PreparedSequence], ranges: Sequence[tuple[int, int]], state: Any,
               device: torch.device) -> tuple[torch.Tensor, torch.Tensor, Any]:
    """One forward pass over chunk ``ranges[i]`` of ``seqs[i]`` (padded to the longest with invalid frames)."""
    n = len(seqs)
    t = max(b - a for a, b in ranges)
    pos = torch.zeros(n, t, NUM_SENSORS, 3)
    rot = torch.zeros(n, t, NUM_SENSORS, 3, 3)
    mask = torch.zeros(n, t, NUM_SENSORS, dtype=torch.bool)
    fv = torch.zeros(n, t, dtype=torch.bool)
    for i, (s, (a, b)) in enumerate(zip(seqs, ranges)):
        pos[i, : b - a] = s.positions[a:b]
        rot[i, : b - a] = s.rotations[a:b]
        mask[i, : b - a] = s.mask[a:b]
        fv[i, : b - a] = s.frame_valid[a:b]
    batch = {"positions": pos.to(device), "rotations": rot.to(device), "mask": mask.to(device),
             "frame_valid": fv.to(device),
             "offset_t": torch.stack([s.offset_t for s in seqs]).to(device),
             "offset_r": torch.stack([s.offset_r for s in seqs]).to(device)}
    out = estimator(batch, state)
    return out["theta"].detach().float().cpu(), out["beta"].detach().float().cpu(), out["state"]


def predict(estimator, seqs: Sequence[PreparedSequence], chunk: int = DEFAULT_CHUNK, protocol: str = "paper",
            batch: bool = True, progress: Callable[[PreparedSequence], None] | None = None,
            frame_stride: int = 1) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Run ``estimator`` over prepared sequences.

    Chunked models (:func:`is_chunked`) see ``chunk``-frame chunks with the recurrent state carried
    from chunk to chunk (state None = a new sequence for chunk 0); the others see each whole sequence.

    Args:
        estimator: an :class:`~empose_core.models.estimator.Estimator` (put in eval mode here).
        seqs: the sequences (:func:`prepare_sequence`).
        chunk: chunk length in frames (the reference: 256).
        protocol: decides the chunking (:func:`is_chunked`).
        batch: run chunk k of all sequences as one batch (same results); only for the kinds in
            :data:`BATCH_INDEPENDENT_KINDS` (not a bidirectional model), the others always run one
            sequence at a time.
        progress: called with each sequence once its predictions are complete.
        frame_stride: N > 1 runs kinds in :data:`STRIDED_KINDS` only on frames ``0, N, 2N, ...`` (a
            sequence of its own, warm-started frame to frame, chunk boundaries at the same original
            frames); the other kinds ignore it (their metrics are subsampled by the caller).

    Returns:
        per sequence ``(theta (F, 66), beta (F, 10))`` float32 CPU: axis-angle [root in the normalised
        frame | 21 body joints] (rad) and the per-frame predicted shape. With a computed stride, frame f
        holds the result of the computed frame ``f - f % N`` (only those frames are meaningful).
    """
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise InputError(f"chunk: must be a positive number of frames, got {chunk!r}")
    _check_count(frame_stride, "frame_stride")
    cfg = estimator.cfg
    chunked = is_chunked(cfg, protocol)
    strided = computes_strided(cfg, frame_stride)
    originals = list(seqs)
    if strided:
        seqs = [_frames_of(s, slice(None, None, frame_stride)) for s in originals]
    estimator.eval()
    device = estimator.body_model.device  # every model kind renders with its body model
    results: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * len(seqs)
    parts: list[tuple[list[torch.Tensor], list[torch.Tensor]]] = [([], []) for _ in seqs]

    def ranges_of(i: int) -> list[tuple[int, int]]:
        n = originals[i].num_frames
        if strided:
            return _strided_ranges(n, frame_stride, chunk, chunked)
        return chunk_ranges(n, chunk) if chunked else [(0, n)]

    def finish(i: int) -> None:
        th, be = parts[i]
        theta, beta = torch.cat(th, 0), torch.cat(be, 0)
        if strided:  # back to every frame: each holds its computed frame's result
            hold = torch.arange(originals[i].num_frames) // frame_stride
            theta, beta = theta[hold], beta[hold]
        results[i] = (theta, beta)
        parts[i] = ([], [])
        if progress is not None:
            progress(originals[i])

    with torch.no_grad():
        if not batch or not _batchable(cfg):
            for i, s in enumerate(seqs):
                state = None
                for a, b in ranges_of(i):
                    th, be, state = _run_chunk(estimator, [s], [(a, b)], state, device)
                    parts[i][0].append(th[0, : b - a])
                    parts[i][1].append(be[0, : b - a])
                finish(i)
        else:
            order = sorted(range(len(seqs)), key=lambda i: -len(ranges_of(i)))
            all_ranges = {i: ranges_of(i) for i in order}
            state = None
            k = 0
            while True:
                active = [i for i in order if len(all_ranges[i]) > k]  # a prefix of order
                if not active:
                    break
                state = _state_select(state, len(active))
                rng = [all_ranges[i][k] for i in active]
                th, be, state = _run_chunk(estimator, [seqs[i] for i in active], rng, state, device)
                for j, (i, (a, b)) in enumerate(zip(active, rng)):
                    parts[i][0].append(th[j, : b - a])
                    parts[i][1].append(be[j, : b - a])
                    if len(all_ranges[i]) == k + 1:
                        finish(i)
                k += 1
    assert all(r is not None for r in results)
    return results  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------------
# results


@dataclass(eq=False)
class SequenceEvaluation:
    """One evaluated sequence.

    Attributes:
        id, subject, action, canonical_action: from the file name.
        errors: split name -> :class:`PoseErrors` (mm / degrees / m/s^3).
        missing: ``(F,)`` bool, frames in which a split sensor is missing (the ``miss`` frames,
            before the reference-frame filter).
        frame_valid: ``(F,)`` bool, frames with a normalisation reference (evaluated at all).
        theta: ``(F, 66)`` predicted axis-angle (normalised frame); betas ``(F, 10)`` the shape used
            for the metrics (paper: the first frame's, repeated).
        gt_pose: ``(F, 66)`` GT in the same frame; gt_betas ``(10,)``.
        fps: jitter frame rate (Hz); num_nan_readings: readings masked by the reader.
    """

    id: str
    subject: str
    action: str
    canonical_action: str | None
    errors: dict[str, PoseErrors]
    missing: np.ndarray
    frame_valid: np.ndarray
    theta: torch.Tensor
    betas: torch.Tensor
    gt_pose: torch.Tensor
    gt_betas: torch.Tensor
    fps: float
    num_nan_readings: int = 0

    @property
    def num_frames(self) -> int:
        return int(self.missing.shape[0])

    def mpjpe_over_time(self, split: str = "all") -> tuple[np.ndarray, np.ndarray]:
        """``(frame indices (N,), per-frame MPJPE in mm (N,))`` (mean over the 20 MPJPE joints)."""
        e = self.errors[split]
        return e.frame_indices, e.mpjpe_mm.mean(axis=1) if e.frames else np.zeros(0)


def _summary_dict(pe: PoseErrors) -> dict[str, Any]:
    return MetricsTable.from_errors([("x", pe)]).overall.to_dict()


@dataclass(eq=False)
class ModelEvaluation:
    """A model evaluated on a data set under one protocol.

    Attributes:
        label: the model's name in tables (e.g. the ``--model`` argument).
        checkpoint: its checkpoint directory, or None.
        model: ``{"kind", "sensors", "normalisation", "parameters"}``.
        protocol, data, chunk, chunked: how it was run.
        split_sensors: names of the sensors the ``avail``/``miss`` splits look at.
        sequences: one :class:`SequenceEvaluation` per sequence, in file order.
        warnings: what was warned about (also emitted with ``warnings.warn``).
        seconds: wall time of the run (inference + metrics).
        frame_stride: the metrics use every ``frame_stride``-th frame of each sequence.
        max_frames: each sequence was cut to its first ``max_frames`` frames (None: whole sequences).
        computed_frames: frames the model was run on, over all sequences (fewer than the frames with a
            computed stride, :data:`STRIDED_KINDS`).
    """

    label: str
    checkpoint: str | None
    model: dict[str, Any]
    protocol: str
    data: str | None
    chunk: int
    chunked: bool
    split_sensors: tuple[str, ...]
    sequences: list[SequenceEvaluation]
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    frame_stride: int = 1
    max_frames: int | None = None
    computed_frames: int = 0

    def table(self, split: str | None = None) -> MetricsTable:
        """Per-sequence table (reference README layout) plus the pooled overall row for ``split``
        (default: the protocol's, :data:`DEFAULT_SPLIT`)."""
        split = self._split(split)
        return MetricsTable.from_errors([(s.id, s.errors[split]) for s in self.sequences], model=self.label,
                                        split=split)

    def _split(self, split: str | None) -> str:
        split = DEFAULT_SPLIT[self.protocol] if split is None else split
        if split not in SPLITS:
            raise InputError(f"split: unknown split {split!r}, expected one of {list(SPLITS)}")
        return split

    def pooled(self, split: str | None = None) -> PoseErrors:
        """All sequences' errors of ``split`` concatenated (frame-weighted)."""
        split = self._split(split)
        return concatenate_errors([s.errors[split] for s in self.sequences])

    def per_action(self, split: str | None = None, metric: str = "mpjpe_mm") -> dict[str, MetricSummary]:
        """Canonical action (or the file's action name if unknown) -> pooled mean/std of ``metric``, in
        the order of first appearance."""
        split = self._split(split)
        groups: dict[str, list[np.ndarray]] = {}
        for s in self.sequences:
            groups.setdefault(s.canonical_action or s.action, []).append(getattr(s.errors[split], metric))
        return {a: MetricSummary(*summarise(v)) for a, v in groups.items()}

    def per_joint(self, split: str | None = None, metric: str = "mpjpe_mm") -> tuple[tuple[str, ...], np.ndarray]:
        """``(joint names, pooled per-joint mean)`` of ``metric`` ('mpjpe_mm', 'pa_mpjpe_mm': the 20
        MPJPE joints; 'mpjae_deg': the 15 MPJAE joints); NaN where no frame was evaluated."""
        e = getattr(self.pooled(split), metric)
        names = MPJAE_JOINT_NAMES if metric == "mpjae_deg" else MPJPE_JOINT_NAMES
        return tuple(names), (e.mean(axis=0) if e.shape[0] else np.full(len(names), np.nan))

    def to_dict(self, split: str | None = None) -> dict[str, Any]:
        """The JSON object of ``empose eval --json``: the overall metrics of ``split`` (``mpjpe_mm``,
        ``pa_mpjpe_mm``, ``mpjae_deg``, ``jitter``, ``gt_jitter``: ``{"mean", "std"}``; ``frames``,
        ``total_frames``), ``sequences`` (id -> the same keys), ``splits`` (``all``/``avail``/``miss`` ->
        the overall keys), and how it was run."""
        split = self._split(split)
        d = self.table(split).to_dict()
        d["splits"] = {s: _summary_dict(self.pooled(s)) for s in SPLITS}
        d.update({
            "protocol": self.protocol, "data": self.data, "checkpoint": self.checkpoint, "model_config": self.model,
            "chunk": self.chunk if self.chunked else None, "split_sensors": list(self.split_sensors),
            "no_reference_frames": int(sum(int((~s.frame_valid).sum()) for s in self.sequences)),
            "nan_readings": int(sum(s.num_nan_readings for s in self.sequences)),
            "frame_stride": int(self.frame_stride), "max_frames": self.max_frames,
            "computed_frames": int(self.computed_frames),
            "warnings": list(self.warnings), "seconds": round(self.seconds, 3),
        })
        return d


# ------------------------------------------------------------------------------------------------
# evaluation


def _warn(msgs: list[str], msg: str) -> None:
    msgs.append(msg)
    warnings.warn(msg, stacklevel=3)


def evaluate_model(estimator, sequences: Sequence[EmposeSequence], *, label: str = "model",
                   protocol: str = "paper", chunk: int = DEFAULT_CHUNK, offsets: SubjectOffsets | None = None,
                   force: bool = False, pelvis_aware: bool = False, batch: bool = True, fps: float | None = None,
                   progress: Callable[[PreparedSequence], None] | None = None, checkpoint: str | None = None,
                   data: str | None = None, frame_stride: int = 1, max_frames: int | None = None
                   ) -> ModelEvaluation:
    """Evaluate one estimator on sequences under ``protocol`` (see the module docstring).

    Args:
        estimator: an :class:`~empose_core.models.estimator.Estimator` (e.g. from ``load_checkpoint``).
        sequences: :class:`EmposeSequence` items (:func:`load_sequences`).
        label: the model's name in tables.
        protocol: ``'paper'`` or ``'deploy'``.
        chunk: chunk length in frames (256 in the reference).
        offsets: override the sequences' offsets (``--offsets``); ``force`` accepts another subject's.
        pelvis_aware: paper protocol with the pelvis-aware sensor normalisation (not the reference).
        batch: batch equal chunk positions of all sequences (same results, faster).
        fps: jitter frame rate override (Hz).
        progress: called once per sequence when its predictions are done.
        checkpoint, data: recorded in the result.
        frame_stride: evaluate every N-th frame of each sequence (module docstring: the optimisation
            baseline then computes only those frames; no jitter with N > 1).
        max_frames: cut each sequence to its first ``max_frames`` frames before running (None: all).

    Returns:
        :class:`ModelEvaluation` with the errors of every split.

    Raises:
        InputError: unknown protocol, data lacking the model's sensors, offsets of another subject, a
            non-positive ``frame_stride`` / ``max_frames``.
    """
    _check_protocol(protocol)
    _check_count(frame_stride, "frame_stride")
    _check_count(max_frames, "max_frames", allow_none=True)
    t0 = time.perf_counter()
    seqs = list(sequences)
    if not seqs:
        raise InputError("sequences: nothing to evaluate")
    cfg = estimator.cfg
    msgs: list[str] = []
    present = present_sensors(seqs)
    active = tuple(int(i) for i in estimator.active)
    check_model_sensors(active, present, label, data or "data")
    if cfg.normalisation != protocol:
        _warn(msgs, f"model {label!r} was trained with the {cfg.normalisation!r} normalisation but is evaluated "
                    f"under the {protocol!r} protocol; its inputs are normalised differently from its training")
    if protocol == "deploy" and _bidirectional(cfg):
        _warn(msgs, f"model {label!r} is bidirectional (not causal): under the 'deploy' protocol it still "
                    "sees each whole sequence at once, which a live system cannot do")
    for s in seqs:
        gone = [SENSOR_SET_12.names[i] for i in active if bool(present[i]) and not bool(s.sensor_masks[:, i].any())]
        if gone:
            _warn(msgs, f"sequence {s.id}: sensor(s) {gone} of model {label!r} are invalid in every frame")
    base = range(NUM_SENSORS) if protocol == "paper" else active
    split_idx = [i for i in base if bool(present[i])]
    body_model = estimator.body_model
    prepared = [prepare_sequence(s, protocol, offsets=offsets, force=force, pelvis_aware=pelvis_aware,
                                 body_model=body_model, fps=fps) for s in seqs]
    if max_frames is not None:
        prepared = [_frames_of(p, slice(0, max_frames)) for p in prepared]
    preds = predict(estimator, prepared, chunk=chunk, protocol=protocol, batch=batch, progress=progress,
                    frame_stride=frame_stride)
    strided = computes_strided(cfg, frame_stride)
    computed = sum(math.ceil(p.num_frames / frame_stride) if strided else p.num_frames for p in prepared)
    out: list[SequenceEvaluation] = []
    for p, (theta, beta) in zip(prepared, preds):
        betas = beta[:1].expand_as(beta) if protocol == "paper" else beta
        sm = p.sensor_mask[:, split_idx]
        keep = p.frame_valid & stride_mask(p.num_frames, frame_stride)
        errors = {}
        for split in SPLITS:
            fm = frame_split_mask(sm, split) & keep
            errors[split] = pose_metrics(theta, betas, p.gt_pose, p.gt_betas, body_model, frame_mask=fm,
                                         fps=p.fps if frame_stride == 1 else None)
        out.append(SequenceEvaluation(
            id=p.id, subject=p.subject, action=p.action, canonical_action=p.canonical_action, errors=errors,
            missing=(~sm.all(-1)).numpy(), frame_valid=p.frame_valid.numpy(), theta=theta,
            betas=betas.contiguous(), gt_pose=p.gt_pose, gt_betas=p.gt_betas, fps=p.fps,
            num_nan_readings=p.num_nan_readings))
    model_info = {"kind": cfg.kind, "sensors": cfg.sensors, "normalisation": cfg.normalisation,
                  "parameters": int(estimator.num_parameters)}
    return ModelEvaluation(label=label, checkpoint=checkpoint, model=model_info, protocol=protocol, data=data,
                           chunk=chunk, chunked=is_chunked(cfg, protocol),
                           split_sensors=tuple(SENSOR_SET_12.names[i] for i in split_idx), sequences=out,
                           warnings=msgs, seconds=time.perf_counter() - t0, frame_stride=frame_stride,
                           max_frames=max_frames, computed_frames=computed)


def model_label(name: str | os.PathLike) -> str:
    """A short table label for a ``--model`` argument: a shipped name as is; for a directory its name,
    or the run directory's name for ``RUN/checkpoints/best|last``."""
    p = Path(name)
    if p.name in ("best", "last") and p.parent.name == "checkpoints":
        return p.parent.parent.name or str(name)
    return p.name or str(name)


def load_model(name: str | os.PathLike, device: str | torch.device = "cpu", protocol: str = "deploy"):
    """``(estimator, info)`` for a ``--model`` argument.

    Args:
        name: a checkpoint directory, an ``empose train`` run directory, a shipped checkpoint name, a
            built-in optimisation baseline of :data:`OPTIMISATION_MODELS` (``lbfgs_6``, ``lbfgs_12``;
            an existing path of that name wins), or ``PRIMARY+DENOISER[@W]``: an LGD model whose missing
            sensors the denoiser fills in (:mod:`empose_core.models.denoised`).
        device: torch device.
        protocol: the protocol the model will be evaluated under; the optimisation baseline is built
            with that normalisation (``'paper'`` or ``'deploy'``); checkpoints ignore it.

    Returns:
        the estimator and an info dict (config.json's contents plus ``path``; for a baseline
        ``{"path": None, "builtin": name, "model": {...settings}}``).

    Raises:
        ModelFileError: an unknown name (listing the shipped models and the baselines) or a bad checkpoint.
        InputError: a bad device or protocol.
    """
    from empose_core.models.checkpoint import SHIPPED_MODELS_DIR, load_checkpoint, shipped_checkpoints
    from empose_core.models.denoised import load_denoised, parse_spec

    spec = None if Path(name).expanduser().exists() else parse_spec(str(name))
    if spec is not None:
        primary, denoiser, weight = spec
        (p_est, p_info), (d_est, d_info) = (load_model(m, device, protocol) for m in (primary, denoiser))
        est, info = load_denoised(p_est, d_est, weight)
        info.update(primary=p_info, denoiser=d_info,
                    path=f"{p_info.get('path')} + denoiser {d_info.get('path')}, fill weight {est.weight:g}")
        return est, info
    p = Path(name).expanduser()
    builtin = str(name) in OPTIMISATION_MODELS and not p.exists()
    if not builtin and not p.exists() and not (SHIPPED_MODELS_DIR / str(name)).is_dir():
        shipped = shipped_checkpoints()
        raise ModelFileError(f"--model {str(name)!r}: no such checkpoint directory and no shipped model of that "
                             f"name; shipped models: {', '.join(shipped) if shipped else 'none'} (in "
                             f"{SHIPPED_MODELS_DIR}); optimisation baselines: {', '.join(OPTIMISATION_MODELS)}; "
                             "or pass a checkpoint or 'empose train' run directory")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise InputError(f"--device {device!r}: not a torch device ({exc})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {device}: CUDA is not available on this machine")
    if builtin:
        from empose_core.models.optimisation import OptimisationConfig, build_optimisation_baseline

        _check_protocol(protocol)
        cfg = OptimisationConfig(sensors=OPTIMISATION_MODELS[str(name)], normalisation=protocol)
        est = build_optimisation_baseline(cfg, device=dev)
        return est, {"path": None, "builtin": str(name), "model": dataclasses.asdict(cfg)}
    est, info = load_checkpoint(name, device=dev)
    if not est.cfg.is_pose_model:
        raise InputError(f"--model {str(name)!r}: a {est.cfg.kind} checkpoint is one stage of the two-stage "
                         "denoiser, not a pose estimator; combine the stages first: empose model combine --mapper "
                         "MAPPER --ik IK --out DIR, then evaluate DIR")
    return est, info


def evaluate(data: str | os.PathLike, models: Sequence[str | os.PathLike], *, protocol: str = "paper",
             cross_subject: bool = False, chunk: int = DEFAULT_CHUNK, offsets: str | os.PathLike | None = None,
             force: bool = False, pelvis_aware: bool = False, device: str = "cpu", batch: bool = True,
             fps: float | None = None, progress: Callable[[PreparedSequence], None] | None = None,
             labels: Sequence[str] | None = None, on_start: Callable[[int], None] | None = None,
             num_threads: int | None = 1, frame_stride: int = 1, max_frames: int | None = None
             ) -> dict[str, ModelEvaluation]:
    """Evaluate several checkpoints on one data folder (what ``empose eval`` runs).

    Args:
        data: EM-POSE-format folder; ``cross_subject`` reads its ``hold_out/`` folder instead.
        models: checkpoint directories, run directories, shipped names or the optimisation baselines
            :data:`OPTIMISATION_MODELS` (built with the ``protocol``'s normalisation, :func:`load_model`).
        offsets: a ``<subject>_offsets.npz`` to give the models instead of each sequence's offsets.
        labels: table labels (default :func:`model_label`, made unique).
        on_start: called once with the number of (model, sequence) runs ahead, after the models and
            the data were read (e.g. to size a progress bar).
        num_threads: torch intra-op threads while evaluating (restored afterwards); None = leave as is.
            Default 1: the LGD forward/backward is many small tensor ops, where more threads mostly
            wait on each other (measured on the shared 2-core development machine, lgd_rnn_12 on
            7,293 frames: 7.5 s wall / 5.0 s CPU with 1 thread, 31 s / 22 s with 2). The numbers do not
            depend on it beyond float rounding.
        frame_stride, max_frames: :func:`evaluate_model` (``--frame-stride``, ``--max-frames``).
        other arguments: :func:`evaluate_model`.

    Returns:
        label -> :class:`ModelEvaluation`, in the given order.
    """
    _check_protocol(protocol)
    if not models:
        raise InputError("--model: give at least one model")
    if num_threads is not None and (isinstance(num_threads, bool) or not isinstance(num_threads, int)
                                    or num_threads < 1):
        raise InputError(f"--threads: must be a positive integer, got {num_threads!r}")
    if labels is not None and len(labels) != len(models):
        raise InputError(f"labels: {len(labels)} labels for {len(models)} models")
    _check_count(frame_stride, "--frame-stride")
    _check_count(max_frames, "--max-frames", allow_none=True)
    prev_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        return _evaluate(data, models, protocol, cross_subject, chunk, offsets, force, pelvis_aware, device, batch,
                         fps, progress, labels, on_start, frame_stride, max_frames)
    finally:
        torch.set_num_threads(prev_threads)


def _evaluate(data, models, protocol, cross_subject, chunk, offsets, force, pelvis_aware, device, batch, fps,
              progress, labels, on_start, frame_stride, max_frames) -> dict[str, ModelEvaluation]:
    off = load_offsets_override(offsets) if offsets is not None else None
    loaded = [(m, *load_model(m, device, protocol=protocol)) for m in models]  # fail on a bad name before reading data
    seqs = load_sequences(data, cross_subject=cross_subject)
    where = str(Path(data) / HOLD_OUT_DIR) if cross_subject else str(data)
    if on_start is not None:
        on_start(len(loaded) * len(seqs))
    results: dict[str, ModelEvaluation] = {}
    for k, (m, est, info) in enumerate(loaded):
        label = labels[k] if labels is not None else model_label(m)
        base, n = label, 2
        while label in results:
            label, n = f"{base}#{n}", n + 1
        results[label] = evaluate_model(est, seqs, label=label, protocol=protocol, chunk=chunk, offsets=off,
                                        force=force, pelvis_aware=pelvis_aware, batch=batch, fps=fps,
                                        progress=progress, checkpoint=info.get("path"), data=where,
                                        frame_stride=frame_stride, max_frames=max_frames)
    return results
