"""Every output topic of the estimator node for a whole recording at once (batched, as CDR bytes).

:class:`EstimatorOutputs` turns the per-frame results of the streaming estimator (an
:class:`~empose_core.streaming.OfflineResult`, which equals ``step()`` frame by frame) into the messages
that :class:`~empose_ros.estimator_node.EstimatorNode` publishes for the same frames, with the same
parameters (:class:`~empose_ros.params.EstimatorParams`): ``body_estimate`` (every frame), ``/tf``,
``joint_states``, ``teleop/*`` (valid frames), ``body_markers`` (valid frames at ``viz_rate``),
``robot_description`` (the mean shape at the start, then whenever a link of the estimated shape moves
by more than ``urdf_update_tolerance``, checked every 0.5 s of stamps), ``/tf_static`` (once) and
``/diagnostics`` (every ``diagnostics_period`` seconds of stamps). Every message carries the tracker
frame's stamp; it is also the message's log time in the output bag.

The maths is the node's, vectorised over frames (the same rotation helpers, in float64); messages of
one layout are filled from a :class:`~empose_ros.bag.cdr.Template`, so a frame costs microseconds
instead of the node's ~2 ms. ``test/test_bag_eval.py`` checks the bytes decode to the node's messages.

Differences from the live node, by design: ``BodyEstimate.latency`` is the offline processing time per
frame (the live latency depends on the machine and the transport); joint states, teleop targets and
markers are always written (the live node skips them without subscribers); ``max_input_age_s`` does
not apply (every frame is processed); the diagnostics summarise each window of the recording.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS
from empose_ros import qos as Q
from empose_ros.bag.cdr import CdrBuilder, Template, split_stamps
from empose_ros.estimator_node import (BODY_ESTIMATE, DIAGNOSTIC_ARRAY, JOINT_STATE, MARKER_ARRAY,
                                       MARKER_LINE_LIST, MARKER_SPHERE_LIST, NUM_JOINTS, POSE_STAMPED,
                                       STRING, TELEOP_JOINTS,
                                       TF_MESSAGE, URDF_CHECK_PERIOD_NS, output_frames, static_transforms, teleop_transform)
from empose_ros.params import ESTIMATOR_NODE_NAME, EstimatorParams
from empose_ros.runtime import NS_PER_S, resolve_topic

_PARENTS = np.array(SMPL_BODY_PARENTS)


@dataclass
class FrameInputs:
    """The tracker frames as the node hands them to the estimator (after its checks).

    Attributes:
        stamps_ns: ``(T,)`` int64 capture stamps; counters: ``(T,)`` device frame counters.
        positions: ``(T, S, 3)`` float64 (zero where invalid); mask: ``(T, S)`` bool (valid after dropping
            bad readings); None for frames of another shape (no sensor markers for them).
        absent: ``(T, M)`` bool, the model's sensors missing or invalid in each frame.
        dropped: ``(T,)`` frames lost before each frame (counter gaps).
    """

    stamps_ns: np.ndarray
    counters: np.ndarray
    positions: np.ndarray | None
    mask: np.ndarray | None
    absent: np.ndarray
    dropped: np.ndarray


@dataclass
class FrameResults:
    """Per-frame estimator results (world frame, SMPL axes), as :class:`~empose_core.streaming.OfflineResult`."""

    pose: np.ndarray                # (T, 22, 3) axis-angle
    betas: np.ndarray               # (T, 10)
    joints: np.ndarray              # (T, 22, 3)
    joint_orientations: np.ndarray  # (T, 22, 3, 3)
    trans: np.ndarray               # (T, 3)
    valid: np.ndarray               # (T,) bool
    reasons: Sequence[str]
    paths: Sequence[str]
    confidence: np.ndarray          # (T,)
    latency_ns: np.ndarray          # (T,) int64


def _quats(mats: np.ndarray) -> np.ndarray:
    from empose_core.rotations import matrix_to_quaternion

    if mats.shape[0] == 0:
        return np.zeros(mats.shape[:-2] + (4,))
    return matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(mats, dtype=np.float64))).numpy()


class EstimatorOutputs:
    """Builds the estimator node's messages (module docstring).

    Args:
        params: the node's parameters.
        body_model: the model's body model (rest joints for the URDF).
        model_name: ``BodyEstimate.model`` (the body model's name).
        model_sensors: the model's sensor names (diagnostics).
        node_name, namespace: for topic name resolution (the node's defaults).
    """

    def __init__(self, params: EstimatorParams, body_model: Any, model_name: str, model_sensors: Sequence[str],
                 node_name: str = ESTIMATOR_NODE_NAME, namespace: str = "") -> None:
        from empose_ros.urdf import URDF_JOINT_NAMES

        self.p = p = params
        self.body_model = body_model
        self.model_name = model_name
        self.model_sensors = tuple(model_sensors)
        self.joint_names = tuple(SMPL_BODY_JOINT_NAMES[:NUM_JOINTS])
        self.urdf_joint_names = tuple(URDF_JOINT_NAMES)
        self.tf_children, self.tf_parents, self.urdf_root_frame = output_frames(p, self.joint_names)
        self.teleop_r, self.teleop_t = teleop_transform(p)
        self.teleop_idx = [self.joint_names.index(n) for n in TELEOP_JOINTS]
        res = lambda n: resolve_topic(n, namespace, node_name)  # noqa: E731
        out = Q.publisher_qos(p.output_qos_depth, p.output_qos_reliability)
        self.topics: list[tuple[str, str, Q.QosSpec]] = [(res(p.estimate_topic), BODY_ESTIMATE, out)]
        if p.publish_tf or p.publish_urdf:
            self.topics.append(("/tf", TF_MESSAGE, Q.TF))
        self.topics.append(("/tf_static", TF_MESSAGE, Q.TF_STATIC))
        if p.publish_urdf:
            self.topics += [(res(p.joint_states_topic), JOINT_STATE, out), (res(p.urdf_topic), STRING, Q.LATCHED)]
        if p.publish_teleop:
            self.topics += [(res(p.teleop_topic_prefix + n), POSE_STAMPED, out) for n in TELEOP_JOINTS]
        self.topics.append((res(p.markers_topic), MARKER_ARRAY, out))
        if p.diagnostics_period > 0:
            self.topics.append(("/diagnostics", DIAGNOSTIC_ARRAY, Q.DEFAULT))
        self.estimate_topic = res(p.estimate_topic)
        self.joint_states_topic = res(p.joint_states_topic)
        self.urdf_topic = res(p.urdf_topic)
        self.teleop_topics = [res(p.teleop_topic_prefix + n) for n in TELEOP_JOINTS]
        self.markers_topic = res(p.markers_topic)

    # ------------------------------------------------------------------------------------------------------
    def messages(self, frames: FrameInputs, results: FrameResults) -> list[tuple[int, str, bytes]]:
        """Every output message as ``(stamp_ns, topic, cdr_bytes)``, in the order the node publishes them."""
        p = self.p
        n = len(frames.stamps_ns)
        stamps = np.asarray(frames.stamps_ns, dtype=np.int64)
        out: list[tuple[int, int, int, str, bytes]] = []  # (stamp, frame index, order, topic, data)

        def add(i: int, order: int, topic: str, data: bytes) -> None:
            out.append((int(stamps[i]), i, order, topic, data))

        if n == 0:
            return []
        # /tf_static and the mean-shape URDF come first, as at the node's start
        out.append((int(stamps[0]), -1, 0, "/tf_static", self._tf_static(int(stamps[0]))))
        urdf_state = {"betas": None, "offsets": None}
        if p.publish_urdf:
            text = self._urdf_update(np.zeros(10), urdf_state, force=True)
            out.append((int(stamps[0]), -1, 1, self.urdf_topic, CdrBuilder().string(text).bytes()))
        for i, data in zip(range(n), self._estimates(stamps, frames.counters, results)):
            add(i, 0, self.estimate_topic, data)
        v = np.flatnonzero(np.asarray(results.valid, dtype=bool))
        if v.size:
            self._body(v, stamps, frames, results, urdf_state, add)
        if p.diagnostics_period > 0:
            for t, data in self._diagnostics(stamps, frames, results):
                out.append((t, n, 9, "/diagnostics", data))
        out.sort(key=lambda e: (e[0], e[1], e[2]))
        return [(t, topic, data) for t, _, _, topic, data in out]

    # ------------------------------------------------------------------------------------------------------
    def _tf_static(self, stamp: int) -> bytes:
        from empose_ros.msgs.convert import serialize, tf_message

        return serialize(tf_message(static_transforms(self.p, stamp)), TF_MESSAGE)

    def _urdf_update(self, betas: np.ndarray, state: dict, force: bool = False,
                     rest: np.ndarray | None = None) -> str | None:
        """The node's ``_update_urdf``: the URDF text to publish for ``betas``, or None (``rest``: the rest
        joints of ``betas`` if already computed)."""
        from empose_ros.urdf import human_urdf, link_offsets, rest_joints_for

        b = np.asarray(betas, dtype=np.float64)
        if not force and state["betas"] is not None and np.array_equal(b, state["betas"]):
            return None
        rest = rest_joints_for(b, self.body_model) if rest is None else rest
        off = link_offsets(rest)
        state["betas"] = b.copy()
        if not force and state["offsets"] is not None and \
                np.abs(off - state["offsets"]).max() <= self.p.urdf_update_tolerance:
            return None
        state["offsets"] = off
        return human_urdf(rest)

    def _estimates(self, stamps: np.ndarray, counters: np.ndarray, r: FrameResults) -> list[bytes]:
        from empose_core.rotations import axis_angle_to_quaternion

        n = len(stamps)
        pose = np.asarray(r.pose, dtype=np.float32)
        root_q = axis_angle_to_quaternion(torch.from_numpy(pose[:, 0].astype(np.float64))).numpy()
        trans = np.asarray(r.trans, dtype=np.float32).astype(np.float64)
        bad = ~(np.isfinite(root_q).all(-1) & np.isfinite(trans).all(-1))
        root_q[bad] = (0.0, 0.0, 0.0, 1.0)
        trans[bad] = 0.0
        sec, nsec = split_stamps(stamps)
        lat = np.maximum(np.asarray(r.latency_ns, dtype=np.int64), 0)
        lsec, lnsec = split_stamps(lat)
        conf = np.clip(np.asarray(r.confidence, dtype=np.float64), 0.0, 1.0).astype(np.float32)
        betas = np.asarray(r.betas, dtype=np.float32)
        joints = np.asarray(r.joints, dtype=np.float32).astype(np.float64)
        body = pose[:, 1:NUM_JOINTS].reshape(n, -1)
        valid = np.asarray(r.valid, dtype=bool)
        finite = np.isfinite(pose).reshape(n, -1).all(-1) & np.isfinite(betas).all(-1) & \
            np.isfinite(joints).reshape(n, -1).all(-1) & np.isfinite(np.asarray(r.trans)).all(-1) & \
            np.isfinite(np.asarray(r.joint_orientations)).reshape(n, -1).all(-1)
        res: list[bytes | None] = [None] * n
        groups: dict[str, list[int]] = {}
        for i in range(n):
            if valid[i] and finite[i]:
                groups.setdefault(str(r.paths[i]), []).append(i)
        for path, idx in groups.items():
            b = CdrBuilder().header(0, self.p.tracker_frame, "h").string(self.model_name)
            b.seq_f32(np.zeros(betas.shape[1]), "betas").f64s(np.zeros(4), "q").seq_f32(np.zeros(body.shape[1]), "pose")
            b.f64s(np.zeros(3), "t").strings(self.joint_names).u32(NUM_JOINTS).f64s(np.zeros(3 * NUM_JOINTS), "j")
            b.boolean(True).string("").f32(0.0, "c").string(path).stamp(0, "l").u64(0, "f")
            ix = np.array(idx)
            msgs = Template(b).fill(len(ix), {
                "h.sec": sec[ix], "h.nsec": nsec[ix], "betas": betas[ix], "q": root_q[ix], "pose": body[ix],
                "t": trans[ix], "j": joints[ix].reshape(len(ix), -1), "c": conf[ix], "l.sec": lsec[ix],
                "l.nsec": lnsec[ix], "f": np.asarray(counters, dtype=np.uint64)[ix]})
            for k, i in enumerate(idx):
                res[i] = msgs[k]
        for i in range(n):
            if res[i] is not None:
                continue
            reason = str(r.reasons[i]) if not valid[i] else "non_finite_output: the estimator produced NaN/inf"
            b = CdrBuilder().header(int(stamps[i]), self.p.tracker_frame).string(self.model_name).seq_f32([])
            b.f64s(root_q[i]).seq_f32([]).f64s(trans[i]).strings([]).u32(0).boolean(False)
            b.string(reason or "invalid").f32(0.0).string("none").stamp(int(lat[i])).u64(int(counters[i]))
            res[i] = b.bytes()
        return res  # type: ignore[return-value]

    def _body(self, v: np.ndarray, stamps: np.ndarray, frames: FrameInputs, r: FrameResults, urdf_state: dict,
              add: Any) -> None:
        from empose_ros.urdf import joint_angles_from_pose

        p = self.p
        k = len(v)
        g = np.asarray(r.joint_orientations, dtype=np.float32)[v].astype(np.float64)
        x = np.asarray(r.joints, dtype=np.float32)[v].astype(np.float64)
        gp = g[:, _PARENTS[1:]]
        loc_r = np.concatenate([g[:, :1], np.einsum("tnji,tnjk->tnik", gp, g[:, 1:])], 1)
        loc_t = np.concatenate([x[:, :1], np.einsum("tnji,tnj->tni", gp, x[:, 1:] - x[:, _PARENTS[1:]])], 1)
        tele_r = np.einsum("ij,tnjk->tnik", self.teleop_r, g[:, self.teleop_idx])
        q_all = _quats(np.concatenate([loc_r, tele_r], 1))
        q_loc, q_tele = q_all[:, :NUM_JOINTS], q_all[:, NUM_JOINTS:]
        sec, nsec = split_stamps(stamps[v])
        if p.publish_tf or p.publish_urdf:
            parents, children, trs, rots = [], [], [], []
            if p.publish_tf:
                parents, children = list(self.tf_parents), list(self.tf_children)
                trs = [loc_t[:, j] for j in range(NUM_JOINTS)]
                rots = [q_loc[:, j] for j in range(NUM_JOINTS)]
            if p.publish_urdf:
                parents.append(p.tracker_frame)
                children.append(self.urdf_root_frame)
                trs.append(x[:, 0])
                rots.append(q_loc[:, 0])
            b = CdrBuilder().u32(len(children))
            vals: dict[str, Any] = {}
            for j, (par, ch) in enumerate(zip(parents, children)):
                b.header(0, par, f"h{j}").string(ch).f64s(np.zeros(7), f"x{j}")
                vals[f"h{j}.sec"], vals[f"h{j}.nsec"] = sec, nsec
                vals[f"x{j}"] = np.concatenate([trs[j], rots[j]], -1)
            for i, data in zip(v, Template(b).fill(k, vals)):
                add(int(i), 1, "/tf", data)
        if p.publish_urdf:
            pose_v = torch.from_numpy(np.asarray(r.pose, dtype=np.float32)[v])
            angles = joint_angles_from_pose(pose_v).astype(np.float64)
            b = CdrBuilder().header(0, "", "h").strings(self.urdf_joint_names)
            b.seq_f64(np.zeros(angles.shape[1]), "a").seq_f64([]).seq_f64([])
            for i, data in zip(v, Template(b).fill(k, {"h.sec": sec, "h.nsec": nsec, "a": angles})):
                add(int(i), 2, self.joint_states_topic, data)
            checked = -(10 ** 18)
            betas = np.asarray(r.betas, dtype=np.float32).astype(np.float64)
            due = []
            for i in v:  # the node compares the shape with the published URDF every 0.5 s of stamps
                if stamps[i] - checked >= URDF_CHECK_PERIOD_NS:
                    checked = int(stamps[i])
                    due.append(int(i))
            bm = self.body_model
            with torch.no_grad():  # the rest joints of every checked shape in one call
                rest = bm.rest_joints(torch.from_numpy(betas[due]).to(dtype=bm.dtype, device=bm.device))
            rest = rest[:, :NUM_JOINTS].detach().cpu().double().numpy()
            for j, i in enumerate(due):
                text = self._urdf_update(betas[i], urdf_state, rest=rest[j])
                if text is not None:
                    add(i, 3, self.urdf_topic, CdrBuilder().string(text).bytes())
        if p.publish_teleop:
            sel = self.teleop_idx
            t = np.einsum("tnj,ij->tni", x[:, sel], self.teleop_r) + self.teleop_t
            for m, topic in enumerate(self.teleop_topics):
                b = CdrBuilder().header(0, p.teleop_frame, "h").f64s(np.zeros(7), "x")
                msgs = Template(b).fill(k, {"h.sec": sec, "h.nsec": nsec,
                                            "x": np.concatenate([t[:, m], q_tele[:, m]], -1)})
                for i, data in zip(v, msgs):
                    add(int(i), 4 + m, topic, data)
        period = int(NS_PER_S / p.viz_rate) if p.viz_rate > 0 else 0
        last = -(10 ** 18)
        due = []
        for row, i in enumerate(v):
            if stamps[i] - last >= period:
                last = int(stamps[i])
                due.append(row)
        self._markers(due, v, x, frames, stamps, add)

    def _marker(self, b: CdrBuilder, slot: str, ns: str, kind: int, npoints: int,
                scale: tuple[float, float, float], color: tuple[float, float, float, float], life: int) -> None:
        b.header(0, self.p.tracker_frame, slot + "h").string(ns).i32(0).i32(kind).i32(0)
        b.pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)).f64s(scale)
        for c in color:
            b.f32(c)
        b.stamp(life).boolean(False).u32(npoints)
        b.f64s(np.zeros(3 * npoints), slot + "p")
        b.u32(0).string("").header(0, "").string("").seq_u8([]).u32(0).string("").string("")
        b.string("").seq_u8([]).boolean(False)

    def _markers(self, due: list[int], v: np.ndarray, x: np.ndarray, frames: FrameInputs, stamps: np.ndarray,
                 add: Any) -> None:
        """The node's MarkerArray (skeleton lines, joint spheres, valid sensor spheres) of the frames ``v[due]``,
        one template per number of drawn sensors."""
        p = self.p
        life = int(3 * NS_PER_S / p.viz_rate) if p.viz_rate > 0 else int(0.25 * NS_PER_S)
        groups: dict[int, list[tuple[int, np.ndarray | None]]] = {}
        for row in due:
            i = int(v[row])
            pts = None
            if frames.positions is not None and frames.mask is not None:
                pos, mk = frames.positions[i], frames.mask[i]
                if mk.any() and np.isfinite(pos[mk]).all():
                    pts = pos[mk]
            groups.setdefault(0 if pts is None else len(pts), []).append((row, pts))
        for k, items in groups.items():
            b = CdrBuilder().u32(3 if k else 2)
            self._marker(b, "a", "empose_skeleton", MARKER_LINE_LIST, 2 * (NUM_JOINTS - 1), (0.02, 0.0, 0.0),
                         (0.2, 0.6, 1.0, 1.0), life)
            self._marker(b, "b", "empose_joints", MARKER_SPHERE_LIST, NUM_JOINTS, (0.04, 0.04, 0.04),
                         (0.1, 0.3, 0.9, 1.0), life)
            if k:
                self._marker(b, "c", "empose_sensors", MARKER_SPHERE_LIST, k, (0.05, 0.05, 0.05),
                             (1.0, 0.5, 0.0, 1.0), life)
            rows = np.array([r for r, _ in items])
            j = x[rows]
            sec, nsec = split_stamps(stamps[v[rows]])
            seg = np.stack([j[:, _PARENTS[1:]], j[:, 1:]], axis=2).reshape(len(rows), -1)
            vals = {"ap": seg, "bp": j.reshape(len(rows), -1)}
            for sl in ("a", "b", "c")[:3 if k else 2]:
                vals[sl + "h.sec"], vals[sl + "h.nsec"] = sec, nsec
            if k:
                vals["cp"] = np.stack([pts for _, pts in items]).reshape(len(rows), -1)
            for (row, _), data in zip(items, Template(b).fill(len(rows), vals)):
                add(int(v[row]), 8, self.markers_topic, data)

    def _diagnostics(self, stamps: np.ndarray, frames: FrameInputs, r: FrameResults) -> list[tuple[int, bytes]]:
        """One DiagnosticArray per ``diagnostics_period`` of stamps, with the node's status names and keys."""
        from empose_ros.msgs.convert import (DIAG_ERROR, DIAG_OK, DIAG_WARN, DiagnosticArrayData,
                                             DiagnosticStatusData, diagnostic_array_msg, serialize)

        p = self.p
        period = int(p.diagnostics_period * NS_PER_S)
        valid = np.asarray(r.valid, dtype=bool)
        conf = np.asarray(r.confidence, dtype=np.float64)
        lat_ms = np.asarray(r.latency_ns, dtype=np.float64) / 1e6
        window = (stamps - stamps[0]) // period
        out = []
        total_frames = total_valid = total_dropped = 0
        for w in np.unique(window):
            idx = np.flatnonzero(window == w)
            nf, nv = len(idx), int(valid[idx].sum())
            drop = int(np.asarray(frames.dropped)[idx].sum())
            total_frames += nf
            total_valid += nv
            total_dropped += drop
            span = (stamps[idx[-1]] - stamps[idx[0]]) / NS_PER_S
            rate = (nf - 1) / span if nf > 1 and span > 0 else 0.0
            miss = {s: int(frames.absent[idx, k].sum()) for k, s in enumerate(self.model_sensors)
                    if frames.absent[idx, k].any()}
            reasons: dict[str, int] = {}
            for i in idx[~valid[idx]]:
                key = str(r.reasons[i]).split(":")[0]
                reasons[key] = reasons.get(key, 0) + 1
            if drop or miss:
                level = DIAG_WARN
                bits = ([f"{drop} dropped frames"] if drop else []) + \
                    (["missing sensors " + ",".join(sorted(miss))] if miss else [])
                text = "; ".join(bits)
            else:
                level, text = DIAG_OK, "ok"
            inp = DiagnosticStatusData(level, f"{ESTIMATOR_NODE_NAME}: input", text, p.input_topic, (
                ("rate_hz", f"{rate:.2f}"), ("frames", str(total_frames)), ("frames_in_window", str(nf)),
                ("dropped_frames", str(total_dropped)), ("dropped_in_window", str(drop)),
                ("missing_sensors", ",".join(f"{k}:{c}" for k, c in sorted(miss.items())) or "none")))
            frac = nv / nf if nf else 0.0
            level2 = DIAG_ERROR if frac < 0.5 else DIAG_WARN if frac < 1.0 else DIAG_OK
            text2 = (f"only {100 * frac:.0f} % valid estimates" if frac < 0.5 else
                     f"{100 * frac:.0f} % valid estimates" if frac < 1.0 else "ok")
            lw = lat_ms[idx]
            est = DiagnosticStatusData(level2, f"{ESTIMATOR_NODE_NAME}: estimate", text2, str(p.model), tuple(
                [("valid_fraction", f"{frac:.3f}"), ("valid_frames", str(total_valid)),
                 ("mean_confidence", f"{conf[idx][valid[idx]].mean():.3f}" if nv else "0"),
                 ("processing_ms_mean", f"{lw.mean():.3f}"), ("processing_ms_p99", f"{np.percentile(lw, 99):.3f}"),
                 ("latency_ms_mean", f"{lw.mean():.3f}"), ("latency_ms_max", f"{lw.max():.3f}")]
                + [(f"invalid_{k}", str(c)) for k, c in sorted(reasons.items())]))
            t = int(stamps[idx[-1]])
            out.append((t, serialize(diagnostic_array_msg(DiagnosticArrayData(t, (inp, est))), DIAGNOSTIC_ARRAY)))
        return out
