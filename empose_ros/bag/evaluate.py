"""``empose bag-eval``: run the streaming estimator over a bag, offline, and score it.

Steps (``docs/bags.md``):

1. **read** the tracker stream, the ground truth and the action labels (:func:`~empose_ros.bag.reader.read_bag`;
   MCAP or sqlite3, any writer);
2. **prepare** each frame exactly as the estimator node does before it calls the estimator: a NaN or
   non-unit-quaternion reading marked valid drops that sensor (``bad_reading:=sensor``) or the frame; a
   stamp more than ``reset_on_backwards_s`` before the previous one (a bag loop) starts a new segment
   with a fresh estimator; frame-counter gaps are counted as dropped frames;
3. **estimate** with :meth:`~empose_core.streaming.StreamingEstimator.run_offline` per segment (batched,
   deterministic; equal to ``step()`` frame by frame to float rounding); frames whose sensor names or
   counts change mid-stream, and estimators with a ``fallback_model`` (which ``run_offline`` does not
   use), run ``step()`` frame by frame;
4. **score** against the ground truth when the bag has it: MPJPE, PA-MPJPE, MPJAE (and jitter at the
   bag's rate) per action segment and pooled, on the splits ``all`` / ``avail`` / ``miss`` of the model's
   sensors, over the frames with a valid estimate (invalid ones are counted per reason; ``no_reference``
   frames, before the back sensor is seen, as ``no_reference_frames``);
5. **write** the output bag (``--out``): every output topic of the estimator node
   (:mod:`~empose_ros.bag.outputs`), stamped with the input frames' stamps.

The result dictionary has the keys of ``empose eval --json`` (protocol ``stream``) plus ``bag``,
``latency``, ``dropped_frames``, ``invalid_frames``, ``speed`` and ``output_bag``.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from empose_core.errors import InputError
from empose_ros.bag import rosbag2 as R
from empose_ros.bag.cdr import TrackerRow
from empose_ros.bag.outputs import EstimatorOutputs, FrameInputs, FrameResults
from empose_ros.bag.reader import BagData, read_bag

DEFAULT_MODEL = "lgd_rnn_12"
PROTOCOL = "stream"
QUATERNION_TOL = 1e-3
_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass
class Prepared:
    """The frames as the node gives them to the estimator (step 2 of the module docstring)."""

    inputs: list[Any]              # TrackerInput per frame
    segments: list[tuple[int, int]]  # [start, stop) frame ranges with a fresh estimator each
    uniform: bool                  # same names and sensor count in every frame (run_offline possible)
    frames: FrameInputs
    sensor_mask: np.ndarray        # (T, M) bool: the model's sensors valid in each frame (the splits)
    dropped_sensor_readings: int
    frame_counter_resets: int
    backward_resets: int


def prepare_frames(rows: list[TrackerRow], params: Any, model_sensors: tuple[str, ...]) -> Prepared:
    """Step 2 of the module docstring for decoded tracker messages."""
    from empose_core.sensors import canonical_sensor_name
    from empose_core.streaming.types import TrackerInput

    p = params
    n = len(rows)
    inputs: list[Any] = []
    segments: list[tuple[int, int]] = []
    stamps = np.array([r.stamp_ns for r in rows], dtype=np.int64)
    counters = np.array([r.frame for r in rows], dtype=np.uint64)
    m = len(model_sensors)
    absent = np.ones((n, m), dtype=bool)
    dropped = np.zeros(n, dtype=np.int64)
    first_names = rows[0].names if rows else ()
    s0 = len(first_names)
    uniform = True
    pos_all = np.zeros((n, s0, 3))
    mask_all = np.zeros((n, s0), dtype=bool)
    dropped_readings = counter_resets = backward = 0
    start = 0
    last_stamp: int | None = None
    last_counter: int | None = None
    name_cache: dict[tuple[str, ...], tuple[list[str], np.ndarray]] = {}
    for i, r in enumerate(rows):
        sec, nsec = divmod(int(r.stamp_ns), 1_000_000_000)
        stamp_s = sec + nsec * 1e-9  # as the node: header.stamp.sec + header.stamp.nanosec * 1e-9
        if last_stamp is not None and r.stamp_ns - last_stamp < -p.reset_on_backwards_s * 1e9:
            segments.append((start, i))
            start = i
            backward += 1
            last_stamp = last_counter = None
        if last_counter is not None:
            gap = int(r.frame) - last_counter - 1
            if gap > 0:
                dropped[i] = gap
            elif gap < -1:
                counter_resets += 1
        s = len(r.names)
        if not (s == len(r.positions) == len(r.valid)):
            uniform = False
            inputs.append(TrackerInput(stamp_s, r.positions, r.quaternions, np.asarray(r.valid, bool), r.names))
        else:
            pos, quat, valid = r.positions, r.quaternions, np.asarray(r.valid, dtype=bool)
            finite = np.isfinite(pos).all(-1) & np.isfinite(quat).all(-1)
            norm = np.linalg.norm(np.where(finite[:, None], quat, 0.0), axis=-1)
            drop = valid & ~(finite & (np.abs(norm - 1.0) <= QUATERNION_TOL))
            if drop.any():
                dropped_readings += int(drop.sum())
                valid = valid & ~drop if p.bad_reading == "sensor" else np.zeros_like(valid)
            pos = np.where(valid[:, None], pos, 0.0)
            quat = np.where(valid[:, None], quat, _IDENTITY)
            inputs.append(TrackerInput(stamp_s, pos, quat, valid, r.names))
            if r.names not in name_cache:
                known = []
                for nm in r.names:
                    try:
                        known.append(canonical_sensor_name(nm))
                    except Exception:
                        known.append(nm)
                cols = np.array([known.index(ms) if ms in known else -1 for ms in model_sensors], dtype=np.int64)
                name_cache[r.names] = (known, cols)
            _, cols = name_cache[r.names]
            ok = cols >= 0
            absent[i, ok] = ~valid[cols[ok]]
            if r.names != first_names:
                uniform = False
            elif s == s0:
                pos_all[i] = pos
                mask_all[i] = valid
        if last_stamp is None or r.stamp_ns > last_stamp:
            last_stamp = int(r.stamp_ns)
        if last_counter is None or r.frame > last_counter or r.frame < last_counter - 1:
            last_counter = int(r.frame)
    segments.append((start, n))
    frames = FrameInputs(stamps, counters, pos_all if uniform else None, mask_all if uniform else None, absent,
                         dropped)
    return Prepared(inputs, segments, uniform, frames, ~absent, dropped_readings, counter_resets, backward)


def run_estimator(est: Any, prep: Prepared, progress: Callable[[int], None] | None = None) -> FrameResults:
    """Step 3: the estimates of every frame (:class:`~empose_ros.bag.outputs.FrameResults`; latency = the
    processing time per frame, amortised)."""
    n = len(prep.inputs)
    t0 = time.perf_counter()
    parts: list[dict[str, Any]] = []
    for a, b in prep.segments:
        if b <= a:
            continue
        if prep.uniform and getattr(est, "fallback", None) is None:  # run_offline does not use a fallback
            res = est.run_offline(prep.inputs[a:b])
            parts.append({"pose": res.pose.numpy(), "betas": res.betas.numpy(), "joints": res.joints.numpy(),
                          "jo": res.joint_orientations.numpy(), "trans": res.trans.numpy(),
                          "valid": res.valid.numpy(), "reasons": list(res.reasons), "paths": list(res.paths),
                          "conf": res.confidence.numpy()})
        else:
            est.reset()
            rows = [est.step(f) for f in prep.inputs[a:b]]
            parts.append({"pose": torch.stack([o.pose for o in rows]).numpy(),
                          "betas": torch.stack([o.betas for o in rows]).numpy(),
                          "joints": torch.stack([o.joints for o in rows]).numpy(),
                          "jo": torch.stack([o.joint_orientations for o in rows]).numpy(),
                          "trans": torch.stack([o.trans for o in rows]).numpy(),
                          "valid": np.array([o.valid for o in rows]), "reasons": [o.reason for o in rows],
                          "paths": [o.path for o in rows], "conf": np.array([o.confidence for o in rows])})
        if progress is not None:
            progress(b - a)
    per_frame_ns = int((time.perf_counter() - t0) / max(n, 1) * 1e9)
    cat = lambda k: np.concatenate([q[k] for q in parts]) if parts else np.zeros(0)  # noqa: E731
    return FrameResults(pose=cat("pose"), betas=cat("betas"), joints=cat("joints"), joint_orientations=cat("jo"),
                        trans=cat("trans"), valid=cat("valid").astype(bool),
                        reasons=[x for q in parts for x in q["reasons"]], paths=[x for q in parts for x in q["paths"]],
                        confidence=cat("conf"), latency_ns=np.full(n, per_frame_ns, dtype=np.int64))


def _percentiles(values_ms: np.ndarray) -> dict[str, float] | None:
    v = np.asarray(values_ms, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return {"mean": round(float(v.mean()), 4), "p50": round(float(np.percentile(v, 50)), 4),
            "p95": round(float(np.percentile(v, 95)), 4), "p99": round(float(np.percentile(v, 99)), 4),
            "max": round(float(v.max()), 4), "frames": int(v.size)}


def find_calibration(data: BagData) -> Path | None:
    """``<subject>_offsets.npz`` next to the bag (in its directory or the one above), for the subject named by
    ``custom_data`` ``empose.subject``; None if there is none."""
    subject = data.custom_data.get(R.CUSTOM_SUBJECT)
    if not subject:
        return None
    base = data.path if data.path.is_dir() else data.path.parent
    for d in (base, base.parent):
        f = d / f"{subject}_offsets.npz"
        if f.is_file():
            return f
    return None


def _segments_by_action(stamps: np.ndarray, actions: list[tuple[int, str]],
                        name: str) -> list[tuple[str, str, np.ndarray]]:
    """(sequence id, action, frame indices) per action label; the whole bag when there are none."""
    if not actions:
        return [(name, name, np.arange(len(stamps)))]
    starts = np.array([t for t, _ in actions], dtype=np.int64)
    which = np.searchsorted(starts, stamps, side="right") - 1
    out = []
    before = np.flatnonzero(which < 0)
    if before.size:
        out.append((f"{name}:unlabelled", "unlabelled", before))
    seen: dict[str, int] = {}
    for k, (_, action) in enumerate(actions):
        idx = np.flatnonzero(which == k)
        if idx.size == 0:
            continue
        seen[action] = seen.get(action, 0) + 1
        sid = f"{name}:{action}" + (f"#{seen[action]}" if seen[action] > 1 else "")
        out.append((sid, action, idx))
    return out


def subset_errors(whole: Any, mask_all: torch.Tensor, mask: torch.Tensor) -> Any:
    """The :class:`~empose_core.evaluate.metrics.PoseErrors` that ``pose_metrics`` gives for ``mask``, taken from
    its result for ``mask_all`` (``mask`` within ``mask_all``): the same rows, without running the forward
    kinematics again (jitter keeps the windows whose four frames are all in ``mask``)."""
    from empose_core.evaluate.metrics import PoseErrors, jitter_window_mask

    m_all, m = mask_all.numpy().astype(bool), mask.numpy().astype(bool)
    if np.array_equal(m_all, m):
        return whole
    rows = m[whole.frame_indices]
    jit = gjit = None
    if whole.jitter is not None:
        w_all = jitter_window_mask(torch.from_numpy(m_all)).numpy()
        keep = jitter_window_mask(torch.from_numpy(m)).numpy()[w_all]
        jit, gjit = whole.jitter[keep], whole.gt_jitter[keep]
    return PoseErrors(mpjpe_mm=whole.mpjpe_mm[rows], pa_mpjpe_mm=whole.pa_mpjpe_mm[rows],
                      mpjae_deg=whole.mpjae_deg[rows], jitter=jit, gt_jitter=gjit,
                      frame_indices=whole.frame_indices[rows], total_frames=whole.total_frames, fps=whole.fps)


def score(data: BagData, prep: Prepared, res: FrameResults, est: Any, label: str, checkpoint: str | None,
          seconds: float, warnings: list[str]) -> Any:
    """Step 4: a :class:`~empose_core.evaluate.protocol.ModelEvaluation` (None without ground truth)."""
    from empose_core.evaluate.metrics import SPLITS, frame_split_mask, pose_metrics
    from empose_core.evaluate.protocol import ModelEvaluation, SequenceEvaluation
    from empose_core.rotations import matrix_to_axis_angle, quaternion_to_matrix

    if not data.gt:
        return None
    stamps = prep.frames.stamps_ns
    gt_by_stamp = {g.stamp_ns: g for g in data.gt if g.valid and len(g.body_pose) == 63}
    have = np.array([s in gt_by_stamp for s in stamps.tolist()], dtype=bool)
    if not have.any():
        warnings.append(f"the ground truth on {data.gt_topic} matches no tracker frame by stamp: not scored")
        return None
    if (~have).any():
        warnings.append(f"{int((~have).sum())} tracker frame(s) have no ground truth and are not scored")
    n = len(stamps)
    gt_pose = np.zeros((n, 66), dtype=np.float64)
    gt_betas = np.zeros((n, 10), dtype=np.float64)
    idx = np.flatnonzero(have)
    rows = [gt_by_stamp[int(stamps[i])] for i in idx]
    q = np.stack([g.root_orientation for g in rows])
    gt_pose[idx, :3] = matrix_to_axis_angle(quaternion_to_matrix(torch.from_numpy(q))).numpy()
    gt_pose[idx, 3:] = np.stack([g.body_pose for g in rows]).astype(np.float64)
    k = min(10, min(len(g.betas) for g in rows))
    gt_betas[idx, :k] = np.stack([g.betas[:k] for g in rows])
    pred_pose = np.asarray(res.pose, dtype=np.float64).reshape(n, 66)
    pred_betas = np.asarray(res.betas, dtype=np.float64)
    valid = np.asarray(res.valid, dtype=bool)
    no_ref = np.array([str(r).startswith("no_reference") for r in res.reasons])
    scored = have & valid
    step = np.diff(stamps)
    fps = float(1e9 / np.median(step[step > 0])) if (step > 0).any() else None
    body_model = est.estimator.body_model
    sequences = []
    for sid, action, fidx in _segments_by_action(stamps, data.actions, data.path.name):
        pm, pb = pred_pose[fidx], pred_betas[fidx]
        gm, gb = gt_pose[fidx].copy(), gt_betas[fidx].copy()
        fill = ~have[fidx]  # no GT: compare the prediction with itself (masked out anyway)
        gm[fill], gb[fill] = pm[fill], pb[fill]
        sm = torch.from_numpy(prep.sensor_mask[fidx])
        sc = torch.from_numpy(scored[fidx])
        whole = pose_metrics(torch.from_numpy(pm), torch.from_numpy(pb), torch.from_numpy(gm), torch.from_numpy(gb),
                             body_model, frame_mask=frame_split_mask(sm, "all") & sc, fps=fps)
        errors = {s: subset_errors(whole, frame_split_mask(sm, "all") & sc, frame_split_mask(sm, s) & sc)
                  for s in SPLITS}
        from empose_core.data.empose_format import CANONICAL_ACTIONS

        sequences.append(SequenceEvaluation(
            id=sid, subject=data.custom_data.get(R.CUSTOM_SUBJECT, ""), action=action,
            canonical_action=action if action in CANONICAL_ACTIONS else None, errors=errors,
            missing=~prep.sensor_mask[fidx].all(-1), frame_valid=~no_ref[fidx], theta=torch.from_numpy(pm).float(),
            betas=torch.from_numpy(pb).float(), gt_pose=torch.from_numpy(gm).float(),
            gt_betas=torch.from_numpy(gb[0]).float(), fps=fps or 0.0))
    cfg = est.estimator.cfg
    info = {"kind": cfg.kind, "sensors": cfg.sensors, "normalisation": cfg.normalisation,
            "parameters": int(est.estimator.num_parameters)}
    return ModelEvaluation(label=label, checkpoint=checkpoint, model=info, protocol=PROTOCOL, data=str(data.path),
                           chunk=0, chunked=False, split_sensors=tuple(est.model_sensors), sequences=sequences,
                           warnings=list(warnings), seconds=seconds)


@dataclass
class BagEvalResult:
    """What :func:`bag_eval` computed (``to_dict`` gives the JSON of ``empose bag-eval --json``)."""

    data: BagData
    prep: Prepared
    results: FrameResults
    evaluation: Any                # ModelEvaluation or None (no ground truth)
    split: str
    label: str
    checkpoint: str | None
    calibration: str | None
    output_bag: Path | None
    timings: dict[str, float]
    stats: dict[str, Any]
    warnings: list[str] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.prep.inputs)

    @property
    def realtime_factor(self) -> float:
        """Bag duration / wall time of the whole evaluation (read + estimate + score + write)."""
        total = self.timings.get("total_s", 0.0)
        return self.data.duration_s / total if total > 0 else float("inf")

    def rate_hz(self) -> float | None:
        """The stream's frame rate (median step between stamps), Hz."""
        step = np.diff(self.prep.frames.stamps_ns)
        step = step[step > 0]
        return round(float(1e9 / np.median(step)), 3) if step.size else None

    def invalid_frames(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for v, r in zip(self.results.valid, self.results.reasons):
            if not v:
                key = str(r).split(":")[0]
                out[key] = out.get(key, 0) + 1
        return dict(sorted(out.items()))

    def latency(self) -> dict[str, Any]:
        d = self.data
        stamps = self.prep.frames.stamps_ns
        transport = (d.tracker_log_ns - stamps) / 1e6 if len(d.tracker_log_ns) == len(stamps) else np.zeros(0)
        same = bool(transport.size) and bool(np.all(transport == 0))
        live = np.array([e.latency_ns / 1e6 for e in d.live]) if d.live else np.zeros(0)
        return {"processing_ms_per_frame": round(self.timings.get("estimate_s", 0.0) * 1e3 / max(self.frames, 1), 4),
                "transport_ms": None if same else _percentiles(transport),
                "live_estimator_ms": _percentiles(live)}

    def to_dict(self) -> dict[str, Any]:
        from empose_core.evaluate.metrics import SPLITS

        if self.evaluation is not None:
            out = self.evaluation.to_dict(self.split)
        else:
            out = {k: None for k in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter", "gt_jitter")}
            out.update({"frames": 0, "total_frames": self.frames, "sequences": {}, "units": None,
                        "model": self.label, "split": self.split, "splits": {s: None for s in SPLITS},
                        "protocol": PROTOCOL, "data": str(self.data.path), "checkpoint": self.checkpoint,
                        "model_config": None, "chunk": None, "split_sensors": [],
                        "no_reference_frames": 0, "nan_readings": 0, "warnings": list(self.warnings),
                        "seconds": round(self.timings.get("total_s", 0.0), 3)})
        d = self.data
        inv = self.invalid_frames()
        out["no_reference_frames"] = int(inv.get("no_reference", 0))
        out["nan_readings"] = int(self.prep.dropped_sensor_readings)
        out["warnings"] = list(self.warnings)
        out["bag"] = {"path": str(d.path), "storage": d.storage, "tracker_topic": d.tracker_topic,
                      "ground_truth_topic": d.gt_topic, "frames": self.frames,
                      "duration_s": round(d.duration_s, 6),
                      "rate_hz": self.rate_hz(),
                      "topics": {k: {"type": t, "messages": c} for k, t, c in
                                 ((k, *v) for k, v in sorted(d.topics.items()))},
                      "undecodable_messages": int(d.undecodable), "calibration": self.calibration,
                      "segments": len(self.prep.segments)}
        out["dropped_frames"] = int(self.prep.frames.dropped.sum())
        out["invalid_frames"] = inv
        out["invalid_total"] = int(sum(inv.values()))
        out["valid_frames"] = int(np.asarray(self.results.valid).sum())
        out["latency"] = self.latency()
        t = dict(self.timings)
        out["speed"] = {**{k: round(v, 4) for k, v in t.items()},
                        "frames_per_s": round(self.frames / t["total_s"], 1) if t.get("total_s") else None,
                        "realtime_factor": round(self.realtime_factor, 2)}
        out["stream_stats"] = self.stats
        out["output_bag"] = str(self.output_bag) if self.output_bag is not None else None
        return out


def resolve_params(model: str | None, params: Mapping[str, Any] | None, calibration: str | None,
                   threads: int | None) -> Any:
    """The estimator-node parameters of a bag evaluation (``--param`` values, then the options)."""
    from empose_ros.params import EstimatorParams, resolve

    values = dict(params or {})
    values.pop("use_sim_time", None)
    if model is not None:
        values["model"] = model
    values.setdefault("model", DEFAULT_MODEL)
    if calibration is not None:
        values["calibration"] = "" if calibration.lower() == "none" else calibration
    if threads is not None:
        values["threads"] = threads
    # offline: use the machine (the live node's default of 1 thread is for latency next to other nodes)
    values.setdefault("threads", offline_threads())
    return resolve(EstimatorParams, values, "bag-eval parameters")


def offline_threads() -> int:
    """Default torch threads of an offline bag evaluation: the CPUs, at most 4 (batch-1 LSTM steps
    do not scale further)."""
    import os

    return max(1, min(os.cpu_count() or 1, 4))


def bag_eval(in_bag: str | os.PathLike, out_bag: str | os.PathLike | None = None, *, model: str | None = None,
             params: Mapping[str, Any] | None = None, calibration: str | None = None, threads: int | None = None,
             split: str = "all", tracker_topic: str | None = None, gt_topic: str | None = None,
             compression: str = "zstd", force: bool = False, estimator: Any = None,
             progress: Callable[[str, int, int], None] | None = None) -> BagEvalResult:
    """Evaluate the streaming estimator on a bag (module docstring).

    Args:
        in_bag: bag directory or ``.mcap`` / ``.db3`` file.
        out_bag: write the estimator outputs to this new bag directory (None = do not write).
        model: checkpoint directory / run directory / shipped name (default ``lgd_rnn_12``); overrides ``model``
            in ``params``.
        params: estimator-node parameters (:class:`~empose_ros.params.EstimatorParams` names).
        calibration: ``<subject>_offsets.npz``, or ``'none'``; default: the parameter, else the subject's file
            next to the bag (:func:`find_calibration`), else none.
        threads: torch threads of the estimator (default: ``--param threads:=N``, else
            :func:`offline_threads`).
        split: the split of the headline numbers (``all``, ``avail``, ``miss``).
        tracker_topic, gt_topic: see :func:`~empose_ros.bag.reader.read_bag`.
        compression: chunk compression of the output bag.
        force: replace an existing ``out_bag``.
        estimator: a ready :class:`~empose_core.streaming.StreamingEstimator` (tests); else built from the
            parameters as the node builds it.
        progress: ``progress(stage, done, total)`` with stage ``read``, ``estimate``, ``write``.

    Raises:
        InputError / DataFileError / ModelFileError: bad arguments, bag problems (one line each).
    """
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.protocol import model_label

    if split not in SPLITS:
        raise InputError(f"--split {split!r}: expected one of {list(SPLITS)}")
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    p = resolve_params(model, params, calibration, threads)
    if out_bag is not None:
        out_path = Path(out_bag)
        if out_path.exists() and not force:
            raise InputError(f"--out {out_path}: already exists (choose another name, or --force to replace it)")
        if Path(in_bag).resolve() == out_path.resolve():
            raise InputError("--out: must differ from the input bag")
    t0 = time.perf_counter()
    data = read_bag(in_bag, tracker_topic=tracker_topic, gt_topic=gt_topic,
                    progress=(lambda k, n: progress("read", k, n)) if progress is not None else None)
    timings["read_s"] = time.perf_counter() - t0
    warnings = list(data.warnings)
    calib = p.calibration or None
    if calibration is None and not p.calibration:
        found = find_calibration(data)
        if found is not None:
            calib = str(found)
            from dataclasses import replace

            p = replace(p, calibration=calib)
    if p.max_input_age_s > 0:
        warnings.append("max_input_age_s does not apply offline: every frame is processed")
    t0 = time.perf_counter()
    if estimator is None:
        from empose_ros.estimator_node import make_estimator

        estimator = make_estimator(p)
    timings["load_s"] = time.perf_counter() - t0
    prep = prepare_frames(data.trackers, p, tuple(estimator.model_sensors))
    if not prep.uniform:
        warnings.append("the sensor names or counts change within the bag: estimated frame by frame (slower)")
    n = len(prep.inputs)
    done = [0]

    def est_progress(k: int) -> None:
        done[0] += k
        if progress is not None:
            progress("estimate", done[0], n)

    old_threads = torch.get_num_threads()
    t0 = time.perf_counter()
    try:
        if estimator.threads is None and p.threads:
            torch.set_num_threads(p.threads)
        with torch.inference_mode():
            results = run_estimator(estimator, prep, est_progress)
    finally:
        torch.set_num_threads(old_threads)
    timings["estimate_s"] = time.perf_counter() - t0
    label = model_label(p.model)
    checkpoint = _checkpoint_path(p.model)
    t0 = time.perf_counter()
    evaluation = score(data, prep, results, estimator, label, checkpoint, 0.0, warnings)
    if not data.gt:
        warnings.append("the bag has no ground truth (a BodyEstimate topic "
                        f"{gt_topic or R.GROUND_TRUTH_TOPIC}): no metrics, only validity, latency and speed")
    timings["metrics_s"] = time.perf_counter() - t0
    written = None
    if out_bag is not None:
        t0 = time.perf_counter()
        written = write_outputs(out_bag, p, estimator, prep, results, data, compression=compression, force=force,
                                progress=(lambda k, m: progress("write", k, m)) if progress is not None else None)
        timings["write_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    if evaluation is not None:
        evaluation.seconds = timings["total_s"]
        evaluation.warnings = list(warnings)
    stats = {"frames": n, "segments": len(prep.segments), "backward_resets": prep.backward_resets,
             "frame_counter_resets": prep.frame_counter_resets,
             "dropped_sensor_readings": prep.dropped_sensor_readings}
    return BagEvalResult(data=data, prep=prep, results=results, evaluation=evaluation, split=split, label=label,
                         checkpoint=checkpoint, calibration=calib, output_bag=written, timings=timings, stats=stats,
                         warnings=warnings)


def _checkpoint_path(model: str) -> str | None:
    from empose_core.models.checkpoint import SHIPPED_MODELS_DIR

    p = Path(model).expanduser()
    if p.exists():
        return str(p.resolve())
    shipped = SHIPPED_MODELS_DIR / str(model)
    return str(shipped) if shipped.is_dir() else None


def estimator_model_name(est: Any) -> str:
    """``BodyEstimate.model`` as the node fills it (the body model's name)."""
    bm = est.estimator.body_model
    return str(getattr(bm.data, "name", "") or bm.model_type)


def write_outputs(out_bag: str | os.PathLike, params: Any, est: Any, prep: Prepared, results: FrameResults,
                  data: BagData, compression: str = "zstd", force: bool = False,
                  progress: Callable[[int, int], None] | None = None) -> Path:
    """Step 5: the output bag (every estimator output topic, stamped as the input frames)."""
    from empose_ros.bag.writer import BagWriter

    outs = EstimatorOutputs(params, est.estimator.body_model, estimator_model_name(est), est.model_sensors)
    msgs = outs.messages(prep.frames, results)
    custom = {R.CUSTOM_SOURCE: f"empose bag-eval of {data.path.name} with {params.model}"}
    if data.custom_data.get(R.CUSTOM_SUBJECT):
        custom[R.CUSTOM_SUBJECT] = data.custom_data[R.CUSTOM_SUBJECT]
    with BagWriter(out_bag, compression=compression, overwrite=force, chunk_interval_s=None,
                   custom_data=custom) as bag:
        for name, typename, qos in outs.topics:
            bag.add_topic(name, typename, [qos])
        total = len(msgs)
        for k, (t, topic, payload) in enumerate(msgs):
            bag.write(topic, payload, t)
            if progress is not None and k % 2048 == 0:
                progress(k, total)
    return Path(out_bag)


def format_report(res: BagEvalResult) -> str:
    """The text report of ``empose bag-eval``: what was run, the tables, frames, latency and speed."""
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.tables import comparison_table

    d = res.to_dict()
    b = d["bag"]
    lines = [f"empose bag-eval: {b['path']} ({b['storage']}, {b['frames']} frames, {b['duration_s']:.1f} s"
             + (f" at {b['rate_hz']:g} Hz" if b["rate_hz"] else "") + f"), model {res.label}"
             + (f", calibration {res.calibration}" if res.calibration else ", no calibration (sensors on the skin)")]
    ev = res.evaluation
    if ev is not None:
        lines += ["", ev.table(res.split).to_text(include_jitter=False),
                  "frame splits (all = avail + miss; the model's sensors):"]
        text = comparison_table({s: ev.table(s) for s in SPLITS}, digits=1)
        first, rest = text.split("\n", 1)
        lines.append(first.replace("| model", "| split", 1) + "\n" + rest)
    else:
        lines.append("no ground truth in the bag: no metrics")
    inv = d["invalid_frames"]
    lines.append(f"frames: {b['frames']}, valid {d['valid_frames']}, invalid {d['invalid_total']}"
                 + (" (" + ", ".join(f"{k} {v}" for k, v in inv.items()) + ")" if inv else "")
                 + f", dropped (counter gaps) {d['dropped_frames']}, bad sensor readings dropped {d['nan_readings']}")
    lat = d["latency"]
    parts = [f"processing {lat['processing_ms_per_frame']:.3f} ms/frame (offline, amortised)"]
    if lat["transport_ms"]:
        t = lat["transport_ms"]
        parts.append(f"capture -> recorder p50 {t['p50']:.2f} / p99 {t['p99']:.2f} ms")
    if lat["live_estimator_ms"]:
        t = lat["live_estimator_ms"]
        parts.append(f"recorded live estimator p50 {t['p50']:.2f} / p99 {t['p99']:.2f} / max {t['max']:.2f} ms")
    lines.append("latency: " + "; ".join(parts))
    sp = d["speed"]
    stages = ", ".join(f"{k[:-2]} {sp[k]:.2f} s" for k in ("read_s", "load_s", "estimate_s", "metrics_s", "write_s")
                       if k in sp)
    lines.append(f"speed: {sp['total_s']:.2f} s for {b['duration_s']:.1f} s of recording = "
                 f"{sp['realtime_factor']:.1f}x real time, {sp['frames_per_s']:g} frames/s ({stages})")
    if res.output_bag is not None:
        lines.append(f"output bag: {res.output_bag}")
    return "\n".join(lines)
