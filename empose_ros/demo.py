"""``empose demo``: the sample bag through the default estimator, with a table, the speed and a preview.

Default (offline, about half a minute on a 2-core laptop):

1. the sample bag ``bags/demo_9001`` (synthetic subject 9001: walking, arms, lunges, jumping jacks, 12 EM
   sensors at 60 Hz with the default EM noise, ground truth; :data:`~empose_ros.bag.sample.SAMPLE_BAGS`;
   made again into ``demo_out/`` if the repository's ``bags/`` is not there);
2. ``empose bag-eval`` of it with the shipped ``lgd_rnn_12`` (calibration: the subject's offsets file in the
   bag): a short table (MPJPE, PA-MPJPE, MPJAE per action and overall; all / avail / miss) and the speed;
3. the output bag ``demo_out/demo_9001_estimate/`` with every estimator output topic;
4. the preview: ``demo_out/demo.png`` (one column per action: ground truth with the EM sensors above,
   the estimate below) and ``demo_out/demo.gif`` (the two side by side, 2 s of every action).

``--live`` instead starts the sensor node (simulator, 60 Hz) and the estimator node (``lgd_rnn_12``) as two
processes talking ROS 2-compatible DDS (:mod:`empose_ros.dds_runtime`), records everything they publish
into ``demo_out/live/`` (``empose record``'s recorder, in this process) and shows one live console line:
tracker and estimate rates, the estimator's latency (capture stamp -> publish, p50 / p99 over the last
2 s), the valid fraction and dropped frames. The nodes get their own DDS domain on the loopback
interface unless ``CYCLONEDDS_URI`` / ``--domain-id`` say otherwise.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_OUT = "demo_out"
GIF_SECONDS_PER_ACTION = 2.0
GIF_FPS = 12.0
VIEW_AZIMUTH = 45.0  # degrees from the subject's front (empose_core.visualize.skeleton), turned with each take

_EPILOG = """examples:
  empose demo                          # offline: sample bag -> lgd_rnn_12 -> table, speed, demo_out/demo.{png,gif}
  empose demo --force --out /tmp/demo  # again, elsewhere
  empose demo --live --duration 30     # sensor + estimator nodes as processes over DDS, live rate/latency
  empose demo --bag bags/dropouts_9002 --model runs/lgd_rnn_12

outputs (in --out, default demo_out/): demo.png, demo.gif, <bag>_estimate/ (the estimator's output topics
as a rosbag2 MCAP bag: ros2 bag info / play, or 'empose bag info'), report.json (the bag-eval JSON);
--live: live/ (the recorded session).
more: docs/bags.md (bags, bag-eval, recorder), docs/ros.md (the nodes)."""


def register(subparsers: Any) -> None:
    """Add ``demo`` to the ``empose`` parser."""
    p = subparsers.add_parser(
        "demo", help="the sample bag through the default estimator: metrics, speed, output bag, preview GIF/PNG",
        description="Play the sample recording through the default estimator (lgd_rnn_12), print a short "
                    "metrics table and the speed, write the estimator's output bag and render a preview of the "
                    "estimated skeleton beside the ground truth and the sensors. --live runs the sensor and "
                    "estimator nodes as separate processes over ROS 2-compatible DDS instead.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--bag", default=None, metavar="BAG", help="the bag to play (default: bags/demo_9001)")
    p.add_argument("--model", default="lgd_rnn_12", metavar="NAME|CKPT", help="model (default lgd_rnn_12)")
    p.add_argument("--force", action="store_true", help="replace the outputs of an earlier run in --out")
    p.add_argument("--no-gif", action="store_true", help="skip the animated GIF (the PNG is still drawn)")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="torch threads of the offline run (default: the CPUs, at most 4; --live: 1)")
    p.add_argument("--live", action="store_true", help="run the sensor and estimator nodes live over DDS")
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="--live: seconds to run (default 20)")
    p.add_argument("--rate", type=float, default=60.0, metavar="HZ", help="--live: sensor rate (default 60 Hz)")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="--live: DDS domain (default: a free one in 50-99 on the loopback interface)")
    p.set_defaults(func=run)


def _outputs(out: Path, bag_name: str) -> list[Path]:
    return [out / "demo.png", out / "demo.gif", out / "report.json", out / f"{bag_name}_estimate"]


def find_demo_bag(out: Path, force: bool) -> Path:
    """``bags/demo_9001`` of the repository, or a copy made again into ``out`` when the repository's bags are not
    installed (a non-editable install)."""
    from empose_ros.bag.sample import DEMO_BAG, SAMPLE_BAGS, sample_bags_dir, simulate_bag

    bag = sample_bags_dir() / DEMO_BAG
    if (bag / "metadata.yaml").is_file():
        return bag
    made = out / DEMO_BAG
    if not (made / "metadata.yaml").is_file():
        print(f"sample bag {bag} not found: simulating it into {made}", file=sys.stderr)
        simulate_bag(made, force=True, **SAMPLE_BAGS[DEMO_BAG])
    return made


def run(args: argparse.Namespace) -> int:
    from empose_core.errors import InputError
    from empose_ros.cli import BAG_MODULES, require

    require("empose demo" + (" --live" if args.live else ""), BAG_MODULES + (("cyclonedds",) if args.live else ()))
    if args.live:
        return run_live(args)
    out = Path(args.out)
    bag = Path(args.bag) if args.bag else find_demo_bag(out, args.force)
    existing = [p for p in _outputs(out, bag.name) if p.exists()]
    if existing and not args.force:
        raise InputError(f"{out}: holds the outputs of an earlier run ({', '.join(p.name for p in existing)}); "
                         "pass --force to replace them, or --out DIR")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = _evaluate(bag, out, args)
    print(summary_text(res))
    t1 = time.perf_counter()
    png, gif = render_preview(res, out / "demo.png", None if args.no_gif else out / "demo.gif")
    print(f"preview: {png}" + (f", {gif}" if gif else "") + f" ({time.perf_counter() - t1:.1f} s)")
    print(f"output bag: {res.output_bag}  (empose bag info {res.output_bag})")
    print(f"demo took {time.perf_counter() - t0:.1f} s; the full report: empose bag-eval {bag}")
    return 0


def _evaluate(bag: Path, out: Path, args: argparse.Namespace) -> Any:
    import json

    from empose_ros.bag.evaluate import bag_eval
    from empose_ros.cli import progress_bars

    progress, close = progress_bars(sys.stderr.isatty())
    try:
        res = bag_eval(bag, out / f"{bag.name}_estimate", model=args.model, threads=args.threads, force=True,
                       progress=progress)
    finally:
        close()
    (out / "report.json").write_text(json.dumps(res.to_dict(), indent=2, allow_nan=False) + "\n")
    return res


def summary_text(res: Any) -> str:
    """The demo's short table: per action and overall MPJPE / PA-MPJPE / MPJAE, the splits, and the speed."""
    d = res.to_dict()
    b = d["bag"]
    lines = [f"empose demo: {b['path']} ({b['frames']} frames, {b['duration_s']:.0f} s at {b['rate_hz']:g} Hz, "
             f"12 EM sensors) -> {res.label}"]
    ev = res.evaluation
    if ev is None:
        lines.append("(no ground truth in this bag: no metrics)")
    else:
        lines.append(f"{'':24s} {'frames':>7s} {'MPJPE':>8s} {'PA-MPJPE':>9s} {'MPJAE':>7s}")
        table = ev.table(res.split)
        for r in [*table.sequences, table.overall]:
            name = r.name.split(":", 1)[-1] if r is not table.overall else "all frames"
            lines.append(f"{name:24s} {r.frames:7d} {r.mpjpe_mm.mean:6.1f}mm {r.pa_mpjpe_mm.mean:7.1f}mm "
                         f"{r.mpjae_deg.mean:5.1f}deg")
        sp = d["splits"]
        lines.append("sensors all present / some missing: MPJPE "
                     + " / ".join(f"{sp[s]['mpjpe_mm']['mean']:.1f} mm ({sp[s]['frames']} frames)"
                                  if sp[s]["mpjpe_mm"]["mean"] is not None else f"- ({sp[s]['frames']} frames)"
                                  for s in ("avail", "miss")))
    inv = d["invalid_frames"]
    lines.append(f"valid estimates: {d['valid_frames']} of {b['frames']}"
                 + (" (invalid: " + ", ".join(f"{k} {v}" for k, v in inv.items()) + ")" if inv else ""))
    sp = d["speed"]
    lines.append(f"speed: {sp['total_s']:.1f} s for {b['duration_s']:.0f} s of recording = "
                 f"{sp['realtime_factor']:.1f}x real time ({sp['frames_per_s']:g} frames/s; "
                 f"model {sp['estimate_s']:.1f} s, {d['latency']['processing_ms_per_frame']:.2f} ms/frame)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------
# preview


def preview_tracks(res: Any) -> dict[str, Any]:
    """Per frame of the bag: GT joints, estimated joints, sensor positions / rotations / validity, action,
    per-frame MPJPE (root-relative, mm; NaN without GT), as numpy arrays (world frame, SMPL axes, metres)."""
    from empose_core.rotations import quaternion_to_matrix
    import torch

    data, prep, r = res.data, res.prep, res.results
    stamps = prep.frames.stamps_ns
    gt = {g.stamp_ns: g for g in data.gt if len(g.joint_positions) == 22}
    n = len(stamps)
    have = np.array([int(s) in gt for s in stamps], dtype=bool)
    gtj = np.full((n, 22, 3), np.nan)
    for i in np.flatnonzero(have):
        gtj[i] = gt[int(stamps[i])].joint_positions
    est = np.asarray(r.joints, dtype=np.float64)
    rows = data.trackers
    pos = np.stack([t.positions for t in rows]) if prep.uniform else None
    quat = np.stack([t.quaternions for t in rows]) if prep.uniform else None
    valid = np.stack([t.valid for t in rows]) if prep.uniform else None
    rot = None
    if quat is not None:
        q = np.where(valid[..., None], quat, [0.0, 0.0, 0.0, 1.0])
        rot = quaternion_to_matrix(torch.from_numpy(q)).numpy()
    rel = lambda j: j - j[:, :1]  # noqa: E731
    err = np.linalg.norm(rel(est) - rel(gtj), axis=-1).mean(-1) * 1e3
    actions = np.array([""] * n, dtype=object)
    if data.actions:
        starts = np.array([t for t, _ in data.actions])
        which = np.searchsorted(starts, stamps, side="right") - 1
        for k, (_, a) in enumerate(data.actions):
            actions[which == k] = a
    return {"stamps": stamps, "gt": gtj, "est": est, "pos": pos, "rot": rot, "valid": valid, "have": have,
            "valid_est": np.asarray(r.valid, dtype=bool), "action": actions, "err_mm": err}


def _takes(tr: dict[str, Any]) -> list[tuple[str, np.ndarray]]:
    acts = tr["action"]
    out, seen = [], set()
    for a in acts:
        if a not in seen:
            seen.add(a)
            idx = np.flatnonzero((acts == a) & tr["have"])
            if idx.size:
                out.append((a or "recording", idx))
    return out


def _instants(gtj: np.ndarray, idx: np.ndarray, k: int = 2) -> list[int]:
    """``k`` frames of a take with the most motion: in each of ``k`` equal parts the frame whose root-relative
    joints are farthest from the take's first frame (the T-pose)."""
    rel = gtj[idx] - gtj[idx, :1]
    d = np.linalg.norm(rel - rel[:1], axis=-1).mean(-1)
    out = []
    n = len(idx)
    for j in range(k):  # the middle 80 % of each part, so that two picks are never neighbours
        a, b = int(n * (j + 0.1) / k), max(int(n * (j + 0.9) / k), int(n * (j + 0.1) / k) + 1)
        part = np.arange(a, min(b, n))
        if part.size:
            out.append(int(idx[part[int(np.argmax(d[part]))]]))
    return out


def _panel(ax: Any, joints: np.ndarray, tr: dict[str, Any], i: int, az: float, center: tuple[float, float],
           height: tuple[float, float], title: str, sensors: bool = True) -> None:
    from empose_core.visualize import draw_skeleton

    sp = tr["pos"][i] if sensors and tr["pos"] is not None else None
    sr = tr["rot"][i] if sensors and tr["rot"] is not None else None
    sm = tr["valid"][i] if sensors and tr["valid"] is not None else None
    draw_skeleton(ax, joints, sp, sr, sm, view=az, center=center, half_width=0.5 * (height[1] - height[0]),
                  height=height)
    ax.set_title(title, fontsize=7, pad=2)


def render_preview(res: Any, png: str | os.PathLike, gif: str | os.PathLike | None, dpi: int = 90,
                   gif_dpi: int = 75) -> tuple[Path, Path | None]:
    """Draw the PNG (columns = actions, two instants each; rows = ground truth + sensors, estimate + sensors)
    and the GIF (ground truth | estimate side by side, ``GIF_SECONDS_PER_ACTION`` s of every action at
    ``GIF_FPS``), with pillow. Returns the paths (gif None when not drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from empose_core.errors import InputError
    from empose_core.visualize import heading, project

    tr = preview_tracks(res)
    takes = _takes(tr)
    if not takes:
        raise InputError("demo: the bag has no ground truth to draw the preview against")
    gtj = tr["gt"]
    lo = min(0.0, float(np.nanmin(gtj[..., 1]))) - 0.1
    hi = max(float(np.nanmax(gtj[..., 1])) + 0.1, lo + 1.6)
    height = (lo, hi)
    cols = [(a, i, idx) for a, idx in takes for i in _instants(gtj, idx)]
    fig = Figure(figsize=(1.6 * len(cols), 3.6), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(cols), squeeze=False)
    for c, (a, i, idx) in enumerate(cols):
        az = VIEW_AZIMUTH + heading(gtj[idx[0]])
        center = (float(project(gtj[i, 0], az)[0]), 0.0)
        t = (tr["stamps"][i] - tr["stamps"][idx[0]]) / 1e9
        _panel(axes[0][c], gtj[i], tr, i, az, center, height, f"{a} {t:.1f} s")
        e = tr["err_mm"][i]
        _panel(axes[1][c], tr["est"][i], tr, i, az, center, height,
               f"MPJPE {e:.0f} mm" if np.isfinite(e) and tr["valid_est"][i] else "invalid")
    axes[0][0].set_ylabel("ground truth", fontsize=8, fontweight="bold")
    axes[1][0].set_ylabel(f"estimate ({res.label})", fontsize=8, fontweight="bold")
    fig.suptitle("empose demo: estimated skeleton (bottom) vs ground truth (top); green: EM sensors", fontsize=9)
    fig.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, format="png", metadata={"Software": None})
    gif_path = None
    if gif is not None:
        gif_path = _render_gif(tr, takes, height, res.label, Path(gif), gif_dpi)
    return png, gif_path


def _render_gif(tr: dict[str, Any], takes: list[tuple[str, np.ndarray]], height: tuple[float, float], label: str,
                path: Path, dpi: int) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    from empose_core.visualize import heading, project

    step = tr["stamps"]
    rate = 1e9 / np.median(np.diff(step)[np.diff(step) > 0]) if len(step) > 1 else GIF_FPS
    stride = max(1, int(round(rate / GIF_FPS)))
    frames: list[Any] = []
    fig = Figure(figsize=(4.4, 2.6), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for a, idx in takes:
        mid = len(idx) // 2
        half = int(GIF_SECONDS_PER_ACTION * rate / 2)
        sel = idx[max(0, mid - half):mid + half:stride]
        az = VIEW_AZIMUTH + heading(tr["gt"][idx[0]])
        for i in sel:
            for ax in axes:
                ax.clear()
            center = (float(project(tr["gt"][i, 0], az)[0]), 0.0)
            e = tr["err_mm"][i]
            _panel(axes[0], tr["gt"][i], tr, i, az, center, height, f"ground truth: {a}")
            _panel(axes[1], tr["est"][i], tr, i, az, center, height,
                   f"{label}: {e:.0f} mm" if np.isfinite(e) and tr["valid_est"][i] else f"{label}: invalid")
            fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.9, wspace=0.02)
            canvas.draw()
            img = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
            frames.append(img.convert("RGB").convert("P", palette=Image.ADAPTIVE, colors=48))
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / GIF_FPS), loop=0,
                   optimize=True)
    return path


# ----------------------------------------------------------------------------------------------------------
# --live


def _free_domain() -> int:
    import random

    return random.Random(os.getpid() ^ int(time.time())).randrange(50, 100)


def _node_cmd(which: str, params: dict[str, Any], domain: int) -> list[str]:
    cmd = [sys.executable, "-m", "empose_core.cli.main", "node", which, "--domain-id", str(domain)]
    for k, v in params.items():
        cmd += ["--param", f"{k}:={v}"]
    return cmd


class LiveStats:
    """Rates and latencies of the live demo over a sliding window (fed from the recorder's thread)."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self.trackers: deque[int] = deque()
        self.estimates: deque[tuple[int, float, bool]] = deque()
        self.total_trackers = self.total_estimates = self.valid = 0
        self.dropped = 0
        self._last_counter: int | None = None

    def on_message(self, topic: str, data: bytes, recv_ns: int) -> None:
        from empose_ros.bag.cdr import CdrError, decode_body_estimate
        from empose_ros.bag.record import tracker_frame_counter

        if topic == "/trackers":
            self.trackers.append(recv_ns)
            self.total_trackers += 1
            c = tracker_frame_counter(data)
            if c is not None and self._last_counter is not None and c > self._last_counter + 1:
                self.dropped += c - self._last_counter - 1
            self._last_counter = c if c is not None else self._last_counter
        elif topic == "/body_estimate":
            try:
                e = decode_body_estimate(data)
            except CdrError:
                return
            self.estimates.append((recv_ns, e.latency_ns / 1e6, e.valid))
            self.total_estimates += 1
            self.valid += int(e.valid)
        cut = recv_ns - int(self.window_s * 1e9)
        while self.trackers and self.trackers[0] < cut:
            self.trackers.popleft()
        while self.estimates and self.estimates[0][0] < cut:
            self.estimates.popleft()

    def line(self) -> str:
        tr = len(self.trackers) / self.window_s
        er = len(self.estimates) / self.window_s
        lat = np.array([e[1] for e in self.estimates])
        vf = np.mean([e[2] for e in self.estimates]) if self.estimates else 0.0
        lat_s = f"latency p50 {np.percentile(lat, 50):5.1f} ms p99 {np.percentile(lat, 99):5.1f} ms" if lat.size \
            else "latency    -"
        return (f"trackers {tr:5.1f} Hz | estimates {er:5.1f} Hz | {lat_s} | valid {100 * vf:3.0f} % | "
                f"estimates {self.total_estimates} | dropped frames {self.dropped}")


def run_live(args: argparse.Namespace) -> int:
    from empose_core.errors import InputError
    from empose_core.data.empose_format import write_offsets
    from empose_core.sensors.offsets import random_subject_offsets

    from empose_ros.bag import rosbag2 as R
    from empose_ros.bag.record import Recorder
    from empose_ros.dds_runtime import loopback_config

    if not args.duration > 0:
        raise InputError(f"--duration {args.duration}: expected a positive number of seconds")
    out = Path(args.out)
    live_bag = out / "live"
    if live_bag.exists() and not args.force:
        raise InputError(f"{live_bag}: exists (an earlier --live run); pass --force to replace it, or --out DIR")
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    domain = args.domain_id if args.domain_id is not None else _free_domain()
    if "CYCLONEDDS_URI" not in env:
        env["CYCLONEDDS_URI"] = loopback_config(lease_duration_s=2.0)
        os.environ["CYCLONEDDS_URI"] = env["CYCLONEDDS_URI"]
    seed = 0
    calib = out / "live_offsets.npz"
    write_offsets(calib, random_subject_offsets(seed))  # the simulator's subject (sim_seed 0) wears these
    sensor = {"rate": float(args.rate), "sim_seed": seed, "sim_actions": "walking,arms,lunges,jumping_jacks",
              "qos_depth": 100}
    estimator = {"model": args.model, "calibration": str(calib), "input_qos_reliability": "reliable",
                 "input_qos_depth": 100, "threads": args.threads or 1}
    stats = LiveStats()
    rec = Recorder(live_bag, [R.EMPOSE_TOPICS[n] for n in R.DEFAULT_RECORD_TOPICS], domain_id=domain, force=True,
                   stream=open(os.devnull, "w"), listener=stats.on_message)
    procs: list[subprocess.Popen] = []
    logs = [open(out / f"live_{w}.log", "w") for w in ("sensor", "estimator")]
    stopped = {"flag": False}

    def stop(signum: int, frame: Any) -> None:
        stopped["flag"] = True

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        procs.append(subprocess.Popen(_node_cmd("estimator", estimator, domain), env=env, stdout=logs[1],
                                      stderr=subprocess.STDOUT))
        procs.append(subprocess.Popen(_node_cmd("sensor", sensor, domain), env=env, stdout=logs[0],
                                      stderr=subprocess.STDOUT))
        print(f"empose demo --live: sensor (simulator, {args.rate:g} Hz) and estimator ({args.model}) as two processes "
              f"on DDS domain {domain}; recording to {live_bag}; Ctrl-C to stop", flush=True)
        rec.runtime.start()
        started = None
        while not stopped["flag"]:
            time.sleep(0.5)
            if any(p.poll() is not None for p in procs):
                which = "estimator" if procs[0].poll() is not None else "sensor"
                raise InputError(f"demo --live: the {which} node exited (see {out / f'live_{which}.log'})")
            if started is None:
                if stats.total_estimates:
                    started = time.monotonic()
                elif time.monotonic() - t0 > 120:
                    raise InputError("demo --live: no estimate after 120 s (see the logs in " f"{out})")
                else:
                    sys.stdout.write(f"\rwaiting for the nodes ({time.monotonic() - t0:.0f} s) ... ")
                    sys.stdout.flush()
                    continue
            line = stats.line()
            sys.stdout.write(("\r" + line) if sys.stdout.isatty() else line + "\n")
            sys.stdout.flush()
            if time.monotonic() - started >= args.duration:
                break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        report = rec.report()
        rec.close()
        for f in logs:
            f.close()
    print()
    print(f"live: {stats.total_trackers} tracker frames, {stats.total_estimates} estimates "
          f"({100 * stats.valid / max(stats.total_estimates, 1):.0f} % valid), {stats.dropped} dropped frames")
    for line in report.lines():
        print(line)
    print(f"evaluate the recording offline: empose bag-eval {live_bag} --calibration {calib}")
    return 0
