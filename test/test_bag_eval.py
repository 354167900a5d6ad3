"""``empose bag-eval``: the output bag holds what the estimator node publishes for the same frames, the
metrics (JSON keys of ``empose eval``), splits, dropped / invalid frames, bag loops, bags without ground
truth, the CLI report (tables, latency, speed) and plots."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rosbags")

from bag_helpers import BE, DEMO_BAG, TA, demo_data, estimate_msg, to_plain, tracker_msg  # noqa: E402

from empose_core.cli.main import main as cli  # noqa: E402
from empose_ros import qos as Q  # noqa: E402
from empose_ros.bag.writer import BagWriter  # noqa: E402
from empose_ros.runtime import InMemoryRuntime, ManualClock, messages  # noqa: E402

M = messages()
CALIB = str(DEMO_BAG / "9001_offsets.npz")


def _bag(path: Path, rows, gt=None, actions=None, log_ns=None) -> Path:
    with BagWriter(path, compression="none") as bag:
        bag.add_topic("/trackers", TA, [Q.publisher_qos()])
        if gt is not None:
            bag.add_topic("/ground_truth/body", BE, [Q.DEFAULT])
        if actions:
            bag.add_topic("/ground_truth/action", "std_msgs/msg/String", [Q.DEFAULT])
            for t, a in actions:
                bag.write("/ground_truth/action", M.serialize(M.types["std_msgs/msg/String"](data=a),
                                                              "std_msgs/msg/String"), t)
        for k, r in enumerate(rows):
            bag.write("/trackers", M.serialize(tracker_msg(r), TA), r.stamp_ns if log_ns is None else log_ns[k])
            if gt is not None:
                bag.write("/ground_truth/body", M.serialize(estimate_msg(gt[k]), BE), gt[k].stamp_ns)
    return path


def _damaged_rows():
    """150 frames of the demo bag with bad input the node handles: a NaN reading marked valid, a
    non-unit quaternion, the back sensor missing at the start (no reference yet: invalid) and for 20 frames
    later (held reference), a frame-counter gap of 3."""
    d, rows, gt = demo_data()
    out = []
    for k, r in enumerate(rows):
        r = dataclasses.replace(r, positions=r.positions.copy(), quaternions=r.quaternions.copy(), valid=r.valid.copy())
        if k == 30:
            r.positions[4] = np.nan
        if k == 31:
            r.quaternions[5] *= 1.5
        if k < 10 or 60 <= k < 80:
            back = r.names.index("back")
            r.valid[back] = False
            r.positions[back] = np.nan
            r.quaternions[back] = np.nan
        out.append(dataclasses.replace(r, frame=r.frame + (3 if k >= 100 else 0)))
    return out, gt


def _read_topics(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    return out


def _q_close(a, b, atol):
    """Quaternion messages equal up to sign."""
    qa = np.array([a.x, a.y, a.z, a.w])
    qb = np.array([b.x, b.y, b.z, b.w])
    return np.allclose(qa, qb, atol=atol) or np.allclose(qa, -qb, atol=atol)


def test_output_bag_is_what_the_node_publishes(tmp_path):
    from empose_ros.bag.evaluate import bag_eval
    from empose_ros.estimator_node import EstimatorNode

    rows, gt = _damaged_rows()
    bag = _bag(tmp_path / "in", rows)
    res = bag_eval(bag, tmp_path / "out", calibration=CALIB, params={"diagnostics_period": 1.0})
    ours = _read_topics(tmp_path / "out")

    clock = ManualClock(rows[0].stamp_ns)
    rt = InMemoryRuntime("empose_estimator", {"model": "lgd_rnn_12", "calibration": CALIB}, clock=clock,
                         roundtrip=False)
    node = EstimatorNode(rt)
    for r in rows:
        clock.set_ns(r.stamp_ns)
        rt.deliver("trackers", tracker_msg(r))
    node.close()
    live = {t: rt.published[t] for t in rt.published if rt.published[t]}

    assert set(ours) == set(live) | {"/diagnostics"}
    for topic in live:
        if topic in ("/diagnostics",):
            continue
        assert len(ours[topic]) == len(live[topic]), topic
    # the estimates: stamps, counters, validity and reasons exactly; values to float32 rounding (batched offline
    # vs frame by frame: a few 1e-4 in the shape after four LGD steps, well below a millimetre)
    est_o, est_l = [m for _, m in ours["/body_estimate"]], live["/body_estimate"]
    assert [to_plain(m.header) for m in est_o] == [to_plain(m.header) for m in est_l]
    assert [m.frame for m in est_o] == [m.frame for m in est_l] and est_o[-1].frame == rows[-1].frame
    assert [(m.valid, m.invalid_reason.split(":")[0], m.estimator) for m in est_o] == \
        [(m.valid, m.invalid_reason.split(":")[0], m.estimator) for m in est_l]
    assert sum(not m.valid for m in est_o) >= 10  # no back sensor yet: no reference frame
    for a, b in zip(est_o, est_l):
        np.testing.assert_allclose(a.body_pose, b.body_pose, atol=1e-3)
        np.testing.assert_allclose(a.betas, b.betas, atol=2e-3)
        assert _q_close(a.root_orientation, b.root_orientation, 1e-3)
        pa = np.array([[p.x, p.y, p.z] for p in a.joint_positions]).reshape(-1, 3)
        pb = np.array([[p.x, p.y, p.z] for p in b.joint_positions]).reshape(-1, 3)
        np.testing.assert_allclose(pa, pb, atol=5e-4)
        assert a.model == b.model and a.header.frame_id == b.header.frame_id
    # TF, joint states, teleop targets, markers: same frames, names, values
    for (t, a), b in zip(ours["/tf"], live["/tf"]):
        assert [x.child_frame_id for x in a.transforms] == [x.child_frame_id for x in b.transforms]
        assert [x.header.frame_id for x in a.transforms] == [x.header.frame_id for x in b.transforms]
        assert t == a.transforms[0].header.stamp.sec * 10**9 + a.transforms[0].header.stamp.nanosec
        for x, y in zip(a.transforms, b.transforms):
            assert _q_close(x.transform.rotation, y.transform.rotation, 2e-3)
            tr = lambda t: [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z]  # noqa
            np.testing.assert_allclose(tr(x), tr(y), atol=5e-4)
    for (_, a), b in zip(ours["/joint_states"], live["/joint_states"]):
        assert list(a.name) == list(b.name) and to_plain(a.header) == to_plain(b.header)
        np.testing.assert_allclose(a.position, b.position, atol=5e-3)
    for topic in ("/teleop/left_wrist", "/teleop/right_wrist", "/teleop/head"):
        for (_, a), b in zip(ours[topic], live[topic]):
            assert to_plain(a.header) == to_plain(b.header)
            assert _q_close(a.pose.orientation, b.pose.orientation, 2e-3)
    for (_, a), b in zip(ours["/body_markers"], live["/body_markers"]):
        assert [(m.ns, m.type, len(m.points), to_plain(m.header)) for m in a.markers] == \
            [(m.ns, m.type, len(m.points), to_plain(m.header)) for m in b.markers]
        for ma, mb in zip(a.markers, b.markers):
            np.testing.assert_allclose([[p.x, p.y, p.z] for p in ma.points], [[p.x, p.y, p.z] for p in mb.points],
                                       atol=5e-4)
            assert to_plain([ma.scale, ma.lifetime, ma.pose, ma.texture, ma.mesh_file, ma.text, ma.frame_locked]) == \
                to_plain([mb.scale, mb.lifetime, mb.pose, mb.texture, mb.mesh_file, mb.text, mb.frame_locked])
            c = lambda m: np.float32([m.color.r, m.color.g, m.color.b, m.color.a])  # noqa: E731  (float32 field)
            np.testing.assert_array_equal(c(ma), c(mb))
    assert [m.data for _, m in ours["/robot_description"]][0] == live["/robot_description"][0].data
    st_o, st_l = ours["/tf_static"][0][1].transforms, live["/tf_static"][0].transforms
    assert [(x.header.frame_id, x.child_frame_id, to_plain(x.transform)) for x in st_o] == \
        [(x.header.frame_id, x.child_frame_id, to_plain(x.transform)) for x in st_l]
    # offered QoS of the output bag: latched topics stay latched
    import yaml

    meta = yaml.safe_load((tmp_path / "out" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    dur = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]["durability"]
           for t in meta["topics_with_message_count"]}
    assert dur["/tf_static"] == dur["/robot_description"] == "transient_local" and dur["/tf"] == "volatile"
    d = res.to_dict()
    assert d["dropped_frames"] == 3 and d["nan_readings"] == 2 and d["output_bag"] == str(tmp_path / "out")
    assert d["invalid_frames"] and d["invalid_total"] == sum(not m.valid for m in est_o)


def test_metrics_match_the_eval_json_keys_and_splits(tmp_path):
    from empose_core.data.simulate import simulate_dataset
    from empose_ros.bag.evaluate import bag_eval

    simulate_dataset(tmp_path / "sim", subjects=1, actions=["walking"], minutes_per_action=4 / 60, fps=30,
                     progress=False)
    out = __import__("io").StringIO()
    import contextlib

    with contextlib.redirect_stdout(out):
        assert cli(["eval", "--data", str(tmp_path / "sim"), "--model", "lgd_rnn_12", "--protocol", "deploy",
                    "--json"]) == 0
    ref = json.loads(out.getvalue())
    d, rows, gt = demo_data()
    bag = _bag(tmp_path / "b", rows, gt, actions=[(rows[0].stamp_ns, "walking")])
    res = bag_eval(bag, calibration=CALIB).to_dict()
    assert set(ref) <= set(res), set(ref) - set(res)
    assert set(ref["splits"]) == set(res["splits"]) and set(ref["splits"]["all"]) == set(res["splits"]["all"])
    assert set(next(iter(ref["sequences"].values()))) == set(next(iter(res["sequences"].values())))
    assert list(res["sequences"]) == ["b:walking"] and res["protocol"] == "stream"
    sp = res["splits"]
    assert sp["all"]["frames"] == sp["avail"]["frames"] + sp["miss"]["frames"] == res["frames"]
    assert res["frames"] == res["valid_frames"] <= len(rows)
    assert 0 < res["mpjpe_mm"]["mean"] < 60 and 0 < res["pa_mpjpe_mm"]["mean"] <= res["mpjpe_mm"]["mean"]
    assert res["split_sensors"] == list(__import__("empose_core.sensors", fromlist=["SENSOR_NAMES"]).SENSOR_NAMES)


def test_split_errors_equal_separate_pose_metrics(rng):
    from empose_core.bodymodel import default_body_model
    from empose_core.evaluate.metrics import pose_metrics
    from empose_ros.bag.evaluate import subset_errors

    bm = default_body_model(10)
    n = 40
    pp = torch.from_numpy(rng.normal(scale=0.3, size=(n, 66)))
    gp = pp + torch.from_numpy(rng.normal(scale=0.05, size=(n, 66)))
    pb, gb = torch.zeros(n, 10, dtype=torch.float64), torch.zeros(n, 10, dtype=torch.float64)
    m_all = torch.from_numpy(rng.random(n) > 0.1)
    m = m_all & torch.from_numpy(rng.random(n) > 0.4)
    whole = pose_metrics(pp, pb, gp, gb, bm, frame_mask=m_all, fps=60.0)
    sub = subset_errors(whole, m_all, m)
    ref = pose_metrics(pp, pb, gp, gb, bm, frame_mask=m, fps=60.0)
    for f in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter", "gt_jitter", "frame_indices"):
        np.testing.assert_allclose(getattr(sub, f), getattr(ref, f), rtol=1e-9, atol=1e-9)


def test_a_bag_loop_resets_and_a_bag_without_ground_truth_still_runs(tmp_path):
    from empose_ros.bag.evaluate import bag_eval

    d, rows, gt = demo_data()
    half = len(rows) // 2
    looped = rows[:half] + [dataclasses.replace(r, stamp_ns=r.stamp_ns - 10**10) for r in rows[half:]]
    # a bag of a looping replay: receive (log) times go on, the header stamps jump back by 10 s
    res = bag_eval(_bag(tmp_path / "loop", looped, log_ns=[r.stamp_ns for r in rows]), calibration=CALIB)
    out = res.to_dict()
    assert out["stream_stats"]["backward_resets"] == 1 and out["bag"]["segments"] == 2
    assert out["mpjpe_mm"] is None and out["frames"] == 0 and out["total_frames"] == len(rows)
    assert any("no ground truth" in w for w in res.warnings)
    # the second segment starts fresh: its first frames equal a run on those frames alone
    alone = bag_eval(_bag(tmp_path / "alone", looped[half:]), calibration=CALIB)
    np.testing.assert_allclose(res.results.joints[half:half + 30], alone.results.joints[:30], atol=1e-5)


def test_cli_report_json_and_plots(tmp_path, capsys):
    d, rows, gt = demo_data()
    bag = _bag(tmp_path / "b", rows, gt, actions=[(rows[0].stamp_ns, "walking")])
    assert cli(["bag-eval", str(bag), "--quiet", "--plots", str(tmp_path / "plots"), "--out", str(tmp_path / "o"),
                "--calibration", CALIB]) == 0
    text = capsys.readouterr().out
    for needle in ("empose bag-eval:", "Overall average", "frame splits", "avail", "miss", "latency: processing",
                   "x real time", "output bag:", "plot:"):
        assert needle in text, needle
    assert len(list((tmp_path / "plots").glob("*.png"))) == 3
    assert cli(["bag-eval", str(bag), "--json", "--calibration", "none"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["bag"]["calibration"] is None and d["speed"]["realtime_factor"] > 0
    assert d["latency"]["processing_ms_per_frame"] > 0 and d["bag"]["rate_hz"] == pytest.approx(60.0, rel=1e-3)
    # the output bag exists now: a second run refuses to overwrite it
    assert cli(["bag-eval", str(bag), "--out", str(tmp_path / "o")]) == 2
    assert "already exists" in capsys.readouterr().err
