"""Benchmark of the estimators at inference (``empose bench models``; the default ``empose bench`` suite).

What is measured, per model (a shipped checkpoint of that name if there is one, a checkpoint
directory, else an **untrained** network built from the experiment config of that name, labelled
"untrained weights: timing only"; timings do not depend on the weight values), float32 on the CPU:

* ``stream``: :meth:`~empose_core.streaming.StreamingEstimator.step` latency per frame at batch 1
  (the whole per-frame path: checks, sensor mapping, deploy normalisation, LSTM step, N LGD steps,
  world outputs), p50 / p99 / max over ``frames`` frames after ``warmup`` frames, with 1 and 2 threads;
  also the CPU time of the calling thread per frame (``cpu_p50_ms`` / ``cpu_p99_ms``): on a loaded
  machine the wall-clock latency includes the waits for a core, the thread's CPU time does not (with
  more than one thread the other workers' time is not in it);
* ``offline``: :meth:`~empose_core.streaming.StreamingEstimator.run_offline` frames per second over an
  ``offline_frames`` recording (1 and 2 threads);
* ``reference-style``: the same model run the way the EM-POSE reference computes: the library
  :class:`~empose_core.models.estimator.Estimator` (LGD with ``torch.autograd.grad``) whose renderer
  skins the **full mesh** (all vertices and joints of the body model) and builds the sensor frames from
  full-mesh normals in every LGD step, over 256-frame chunks with the LSTM state carried over, under
  ``torch.no_grad`` (the gradient steps re-enable autograd), 2 threads; its offline frames per second
  over ``reference_frames`` frames (a rate: fewer frames than the lean run to keep the suite short),
  and its streaming latency (T = 1 chunks) over ``reference_stream_frames`` frames;
* ``speedup`` = offline fps / reference-style offline fps (2 threads each);
* with ``compile``: streaming latency of ``StreamingEstimator(compile=True)`` (1 and 2 threads) and
  the compilation time (torch caches compiled code on disk: a second run compiles in seconds);
* with ``int8``: the same streaming latencies (eager, and compiled with ``compile``) with
  ``weights='int8'`` (weight-only int8 LSTM and LGD matrices), and how far its joints are from the
  float32 ones over the offline recording (``int8_joint_diff_mm``: mean / p99 / max, mm);
* with ``fill_in`` (a two-stage denoiser, e.g. ``two_stage_12``): for the LGD models, the streaming
  latency with that denoiser as a ``TwoStageFallback`` in ``'fill'`` mode (the estimator node's
  ``fallback_model``) while the left lower arm sensor is missing in every frame, so both models and
  the fill-in run on every frame (``stream_fill``: 1 and 2 threads; ``stream_fill_p50_ms`` /
  ``stream_fill_p99_ms``: 1 thread; with ``compile`` also ``stream_compiled_fill``, both streams
  compiled);
* ``peak_rss_mb``: the peak resident set size of the process while the lean paths of the model ran
  (``VmHWM`` after resetting it through ``/proc/self/clear_refs``; where that is not possible, the
  process peak so far), and the same for the reference-style path.

Input: a synthetic recording (smooth random motion of the model's body model rendered through the
virtual sensors of all 12 sites, 120 Hz timestamps, all sensors valid), the same for every model.
Timings depend on the machine and its load (``load_average`` is recorded before and after); they
are reported, never asserted.
"""
from __future__ import annotations

import math
import os
import platform
import time
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from empose_core.errors import InputError

DEFAULT_MODELS: tuple[str, ...] = ("lgd_rnn_6", "lgd_rnn_12", "two_stage_12")
REFERENCE_CHUNK = 256
RATE_HZ = 120.0


# ------------------------------------------------------------------------------------------------
# model and input


def resolve_model(spec: str):
    """``(estimator, label, source)`` for a shipped checkpoint name, a checkpoint directory, or an
    experiment config name (untrained network)."""
    from empose_core.models import build_estimator, load_checkpoint, shipped_checkpoints

    if spec in shipped_checkpoints() or os.path.isdir(spec):
        est, info = load_checkpoint(spec)
        return est, "trained checkpoint", str(info.get("path", spec))
    from empose_core.train.trainer import config_names, load_experiment_config

    if f"{spec}_mapper" in config_names() and f"{spec}_ik" in config_names():  # an untrained two-stage model
        from empose_core.config import to_dict
        from empose_core.models import ModelConfig

        m, i = (load_experiment_config(f"{spec}_{s}").model for s in ("mapper", "ik"))
        torch.manual_seed(0)
        cfg = ModelConfig(kind="two_stage", sensors=m.sensors, normalisation=m.normalisation,
                          stages={"mapper": to_dict(m), "ik": to_dict(i)})
        return build_estimator(cfg).eval(), "untrained weights: timing only", f"configs {spec}_mapper + {spec}_ik"
    try:
        cfg = load_experiment_config(spec)
    except Exception as exc:  # noqa: BLE001 - report what the user can pass instead
        raise InputError(f"--models: {spec!r} is neither a shipped checkpoint ({shipped_checkpoints() or 'none'}), "
                         f"a checkpoint directory, nor an experiment config ({', '.join(config_names())}): "
                         f"{exc}") from None
    torch.manual_seed(0)
    return build_estimator(cfg.model).eval(), "untrained weights: timing only", f"config {spec}"


def synthetic_recording(body_model, frames: int, seed: int = 0, rate_hz: float = RATE_HZ):
    """A ``frames``-long stream of the 12 virtual sensors of smooth random motion (SMPL frame):
    ``(SensorMeasurements (T, 12, ...), timestamps (T,))``."""
    from empose_core.sensors.measurements import SensorMeasurements
    from empose_core.sensors.offsets import random_subject_offsets
    from empose_core.sensors.virtual import VirtualSensors

    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64)[:, None] / rate_hz
    freq = 0.2 + 0.8 * torch.rand(1, 66, generator=g, dtype=torch.float64)
    phase = 2 * math.pi * torch.rand(1, 66, generator=g, dtype=torch.float64)
    amp = 0.3 * torch.rand(1, 66, generator=g, dtype=torch.float64)
    pose = amp * torch.sin(2 * math.pi * freq * t + phase)
    pose[:, 1] += 0.5 * t[:, 0]  # slow turn about +y
    trans = torch.stack([0.3 * torch.sin(0.3 * t[:, 0]), 0.9 + 0.02 * torch.sin(2.0 * t[:, 0]),
                         0.3 * torch.cos(0.2 * t[:, 0])], -1)
    betas = torch.randn(10, generator=g, dtype=torch.float64).clamp(-2, 2)
    vs = VirtualSensors(body_model, "12")
    dt = body_model.dtype
    with torch.no_grad():
        m = vs.measurements(pose[None].to(dt), betas.to(dt), trans[None].to(dt), offsets=random_subject_offsets(seed))
    meas = SensorMeasurements(m.positions[0], m.rotations[0], m.mask[0], m.names)
    return meas, t[:, 0].numpy()


# ------------------------------------------------------------------------------------------------
# the reference-style path


class FullMeshRenderer(nn.Module):
    """``SensorRenderer`` of the estimator computed the reference way: full-mesh skinning (all
    vertices and joints) and sensor frames from the full mesh (its faces searched every call)."""

    def __init__(self, estimator):
        super().__init__()
        from empose_core.sensors.sets import SENSOR_SET_12

        vs = estimator.renderer.sensors
        object.__setattr__(self, "_bm", estimator.body_model)
        self.sites = vs.sites.select(SENSOR_SET_12)
        self.register_buffer("active", torch.tensor(estimator.active, dtype=torch.long), persistent=False)

    @property
    def body_model(self):
        return self._bm

    def forward(self, theta, beta, offset_t, offset_r):
        from empose_core.sensors.virtual import virtual_sensors_from_mesh

        bm = self._bm
        out = bm(theta.reshape(-1, 22, 3), beta)
        sp = virtual_sensors_from_mesh(out.vertices, bm.faces, self.sites, offsets=(offset_t, offset_r))
        p, r = sp.positions, sp.rotations
        ref = p[:, 0]
        joints = out.joints[:, :22]
        return (p - ref[:, None]).index_select(1, self.active), r.index_select(1, self.active), joints, joints[:, 0] - ref


def reference_style_estimator(estimator):
    """A copy of ``estimator`` (same weights) whose renderer is a :class:`FullMeshRenderer`."""
    from empose_core.models.estimator import build_estimator

    ref = build_estimator(estimator.cfg, body_model=estimator.body_model)
    ref.load_state_dict(estimator.state_dict())
    ref.eval()
    object.__setattr__(ref, "renderer", FullMeshRenderer(ref))
    object.__setattr__(ref, "reference_style", True)  # two-stage IK: full-mesh forward in every LGD step
    return ref


def _reference_batches(meas, chunk: int):
    from empose_core.sensors.normalisation import deploy_normalise

    pn, rn, mn, frame = deploy_normalise(meas.positions[None], meas.rotations[None], meas.mask[None], 0)
    t = pn.shape[1]
    for s in range(0, t, chunk):
        e = min(t, s + chunk)
        yield {"positions": pn[:, s:e], "rotations": rn[:, s:e], "mask": mn[:, s:e], "frame_valid": frame.valid[:, s:e]}


def run_reference_style(estimator, meas, chunk: int = REFERENCE_CHUNK) -> float:
    """Seconds to run the reference-style estimator over ``meas`` in ``chunk``-frame chunks."""
    ref = reference_style_estimator(estimator)
    state = None
    t0 = time.perf_counter()
    with torch.no_grad():
        for batch in _reference_batches(meas, chunk):
            out = ref(batch, state)
            state = out["state"]
    return time.perf_counter() - t0


# ------------------------------------------------------------------------------------------------
# measurements


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _frame_inputs(meas, stamps, n: int, start: int = 0):
    from empose_core.streaming.types import TrackerInput

    t = meas.positions.shape[0]
    return [TrackerInput(float(stamps[(start + i) % t] + ((start + i) // t) * (t / RATE_HZ)),
                         meas.positions[(start + i) % t], meas.rotations[(start + i) % t],
                         meas.mask[(start + i) % t], meas.names) for i in range(n)]


def _percentiles(ms: np.ndarray) -> dict[str, float]:
    return {"p50_ms": round(float(np.percentile(ms, 50)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "max_ms": round(float(ms.max()), 4), "mean_ms": round(float(ms.mean()), 4)}


#: Shape warm-up of the benchmarked streams (the StreamingEstimator default): its frames are timed
#: apart, since they run the LGD steps with both MLPs and the held-shape frames with the pose MLP only.
BENCH_SHAPE_WARMUP_S = 2.0


#: The sensor missing in every frame of the ``fill_in`` latency (a forearm: a typical dropout).
FILL_BENCH_MISSING = "left_lower_arm"


def bench_stream(estimator, meas, stamps, frames: int, threads: int, warmup: int | None = None,
                 compile: bool = False, weights: str = "float32", fill_in=None) -> dict[str, float]:
    """Streaming latency of one stream: ``warmup`` (default min(100, frames)) untimed frames, a reset,
    then the shape warm-up frames of the new segment (``warmup_*`` entries) and ``frames`` frames with
    the shape held (the steady state: ``p50_ms``, ``p99_ms``, ``max_ms``, ``mean_ms``, CPU times).
    ``fill_in``: a two-stage denoiser filling in :data:`FILL_BENCH_MISSING`, missing in every frame
    (``filled_frames``: the timed frames it filled in)."""
    from empose_core.streaming import StreamingEstimator

    warmup = min(100, frames) if warmup is None else warmup
    if compile:
        # every StreamingEstimator compiles the same method, and dynamo allows 8 compilations of one
        # function per process: a suite of several models would hit that limit and run eagerly
        torch.compiler.reset()
    fallback = None
    if fill_in is not None:
        from empose_core.sensors.measurements import SensorMeasurements
        from empose_core.streaming.two_stage import TwoStageFallback

        fallback = TwoStageFallback(fill_in, mode="fill", threads=threads, shape_warmup_s=BENCH_SHAPE_WARMUP_S,
                                    weights=weights, compile=compile)
        mask = meas.mask.clone()
        mask[:, list(meas.names).index(FILL_BENCH_MISSING)] = False
        meas = SensorMeasurements(meas.positions, meas.rotations, mask, meas.names)
    se = StreamingEstimator(estimator, threads=threads, shape_warmup_s=BENCH_SHAPE_WARMUP_S, compile=compile,
                            weights=weights, fallback=fallback)
    if compile and not se.compiled:
        return {"compiled": False}
    for f in _frame_inputs(meas, stamps, warmup):
        se.step(f)
    se.reset()
    timed = _frame_inputs(meas, stamps, frames + int(math.ceil(BENCH_SHAPE_WARMUP_S * RATE_HZ)) + 1, start=warmup)
    t_first = timed[0].timestamp
    lat, cpu, warm = [], [], []
    filled = 0
    for f in timed:
        in_warmup = f.timestamp - t_first < BENCH_SHAPE_WARMUP_S
        if not in_warmup and len(lat) == frames:
            break
        c0 = time.thread_time()
        est = se.step(f)
        ms = est.latency_s * 1e3
        if in_warmup:
            warm.append(ms)
        else:
            lat.append(ms)
            cpu.append((time.thread_time() - c0) * 1e3)
            filled += est.path == "filled"
    out = _percentiles(np.array(lat))
    cpu_ms = np.array(cpu)
    out["cpu_p50_ms"] = round(float(np.percentile(cpu_ms, 50)), 4)
    out["cpu_p99_ms"] = round(float(np.percentile(cpu_ms, 99)), 4)
    out["frames"] = len(lat)
    w = _percentiles(np.array(warm))
    out.update({f"warmup_{k}": v for k, v in w.items()})
    out["warmup_frames"] = len(warm)
    out["invalid_frames"] = int(se.stats.invalid_total)
    if fill_in is not None:
        out["filled_frames"] = filled
    if compile:
        out["compiled"] = True
        out["compile_seconds"] = round(se.compile_seconds, 1)
        out["compile_options"] = se.compile_options
    return out


def bench_reference_stream(estimator, meas, frames: int, threads: int) -> dict[str, float]:
    ref = reference_style_estimator(estimator)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    state = None
    lat = []
    try:
        with torch.no_grad():
            for i, batch in enumerate(_reference_batches(meas.frames(0, frames + 5), 1)):
                t0 = time.perf_counter()
                out = ref(batch, state)
                state = out["state"]
                if i >= 5:
                    lat.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(old)
    out = _percentiles(np.array(lat) * 1e3)
    out["frames"] = len(lat)
    return out


def default_models() -> list[str]:
    """:data:`DEFAULT_MODELS` (each a shipped checkpoint of that name if there is one, else its config)
    followed by any other shipped checkpoints."""
    from empose_core.models import shipped_checkpoints

    return list(DEFAULT_MODELS) + [m for m in shipped_checkpoints() if m not in DEFAULT_MODELS]


def run_models_bench(models: Sequence[str] | None = None, frames: int = 2000, offline_frames: int = 10000,
                     reference_frames: int = 2560, reference_stream_frames: int = 100,
                     threads: Sequence[int] = (1, 2), chunk: int = 1024, seed: int = 0,
                     reference: bool = True, compile: bool = False, int8: bool = False,
                     fill_in: str | None = None) -> dict[str, Any]:
    """Time every model of ``models`` (module docstring); returns a JSON-ready dict.

    Per model: ``stream_p50_ms`` / ``stream_p99_ms`` / ``stream_max_ms`` and the calling thread's CPU
    time ``stream_cpu_p50_ms`` / ``stream_cpu_p99_ms`` (1 thread), ``stream`` (per thread count),
    ``offline_fps`` (the largest thread count), ``offline`` (per thread count),
    ``reference_style_offline_fps``, ``reference_style_stream`` (1 thread), ``speedup``,
    ``peak_rss_mb`` and ``reference_style_peak_rss_mb``; with ``compile`` also ``stream_compiled``
    (``StreamingEstimator(compile=True)``, per thread count) and ``stream_compiled_p50_ms`` /
    ``stream_compiled_p99_ms`` / ``stream_compiled_cpu_p50_ms`` / ``stream_compiled_cpu_p99_ms`` (1 thread);
    with ``int8`` ``stream_int8`` / ``stream_int8_p50_ms`` / ``stream_int8_p99_ms`` (and with ``compile``
    ``stream_compiled_int8`` / ``stream_compiled_int8_p50_ms`` / ``stream_compiled_int8_p99_ms``) and
    ``int8_joint_diff_mm``. Models without an int8 path (the baselines) get ``int8: null``. With
    ``fill_in`` (a two-stage checkpoint) the LGD models also get ``stream_fill`` (per thread count) and
    ``stream_fill_p50_ms`` / ``stream_fill_p99_ms`` (1 thread).
    """
    from empose_core.streaming import StreamingEstimator

    models = default_models() if models is None else list(models)
    for name, v in (("frames", frames), ("offline_frames", offline_frames), ("reference_frames", reference_frames)):
        if int(v) < 1:
            raise InputError(f"{name} must be positive, got {v}")
    top = max(threads)
    load_before = os.getloadavg()
    rows = []
    recordings: dict[str, tuple] = {}
    for spec in models:
        est, label, source = resolve_model(spec)
        key = est.cfg.body_model
        if key not in recordings:
            recordings[key] = synthetic_recording(est.body_model, max(offline_frames, reference_frames if reference else 1,
                                                                       frames + 100), seed)
        meas, stamps = recordings[key]
        measured = _reset_peak_rss()
        row: dict[str, Any] = {"model": spec, "weights": label, "source": source, "kind": est.cfg.kind,
                               "sensors": est.cfg.sensors, "lgd_iterations": est.cfg.num_iterations if est.cfg.is_lgd
                               else (est.cfg.ik_config.num_iterations if est.cfg.kind == "two_stage" else None), "parameters": est.num_parameters, "stream": {}, "offline": {}}
        for nt in threads:
            row["stream"][str(nt)] = bench_stream(est, meas, stamps, frames, nt)
        off = meas.frames(0, offline_frames)
        for nt in threads:
            se = StreamingEstimator(est, threads=nt)
            se.run_offline(off.frames(0, min(offline_frames, 256)), stamps[:min(offline_frames, 256)])  # warm-up
            res = se.run_offline(off, stamps[:offline_frames], chunk=chunk)
            row["offline"][str(nt)] = {"fps": round(offline_frames / res.seconds, 1), "seconds": round(res.seconds, 3),
                                       "frames": offline_frames}
        row["peak_rss_mb"] = round(_peak_rss_mb(), 1)
        row["peak_rss_method"] = "VmHWM (reset per model)" if measured else "process peak so far"
        one = row["stream"][str(min(threads))]
        row["stream_p50_ms"], row["stream_p99_ms"], row["stream_max_ms"] = one["p50_ms"], one["p99_ms"], one["max_ms"]
        row["stream_cpu_p50_ms"], row["stream_cpu_p99_ms"] = one["cpu_p50_ms"], one["cpu_p99_ms"]
        row["stream_threads"] = min(threads)
        if compile:
            row["stream_compiled"] = {str(nt): bench_stream(est, meas, stamps, frames, nt, compile=True)
                                      for nt in threads}
            comp = row["stream_compiled"][str(min(threads))]
            if comp.get("compiled"):
                row["stream_compiled_p50_ms"], row["stream_compiled_p99_ms"] = comp["p50_ms"], comp["p99_ms"]
                row["stream_compiled_cpu_p50_ms"] = comp["cpu_p50_ms"]
                row["stream_compiled_cpu_p99_ms"] = comp["cpu_p99_ms"]
        if int8:
            _bench_int8(row, est, meas, stamps, frames, threads, compile, off, offline_frames, chunk)
        if fill_in is not None and est.cfg.is_lgd:
            row["fill_in"] = fill_in
            row["stream_fill"] = {str(nt): bench_stream(est, meas, stamps, frames, nt, fill_in=fill_in)
                                  for nt in threads}
            fill = row["stream_fill"][str(min(threads))]
            row["stream_fill_p50_ms"], row["stream_fill_p99_ms"] = fill["p50_ms"], fill["p99_ms"]
            if compile:
                row["stream_compiled_fill"] = {str(nt): bench_stream(est, meas, stamps, frames, nt, compile=True,
                                                                     fill_in=fill_in) for nt in threads}
        row["offline_fps"] = row["offline"][str(top)]["fps"]
        row["offline_threads"] = top
        if reference:
            _reset_peak_rss()
            old = torch.get_num_threads()
            torch.set_num_threads(top)
            try:
                sec = run_reference_style(est, meas.frames(0, reference_frames))
            finally:
                torch.set_num_threads(old)
            row["reference_style_offline_fps"] = round(reference_frames / sec, 1)
            row["reference_style_frames"] = reference_frames
            row["reference_style_stream"] = bench_reference_stream(est, meas, reference_stream_frames, min(threads))
            row["reference_style_peak_rss_mb"] = round(_peak_rss_mb(), 1)
            row["speedup"] = round(row["offline_fps"] / row["reference_style_offline_fps"], 2)
        rows.append(row)
    return {"suite": "models", "torch": torch.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in os.getloadavg()], "dtype": "float32",
            "frames": frames, "offline_frames": offline_frames, "rate_hz": RATE_HZ, "threads": list(threads),
            "rows": rows}


def _bench_int8(row: dict[str, Any], est, meas, stamps, frames: int, threads: Sequence[int], compile: bool, off,
                offline_frames: int, chunk: int) -> None:
    """The ``weights='int8'`` entries of a model's row (see :func:`run_models_bench`)."""
    from empose_core.streaming import StreamingEstimator

    if not (est.cfg.is_lgd or est.cfg.kind == "two_stage"):
        row["int8"] = None
        return
    one = str(min(threads))
    row["stream_int8"] = {str(nt): bench_stream(est, meas, stamps, frames, nt, weights="int8") for nt in threads}
    row["stream_int8_p50_ms"], row["stream_int8_p99_ms"] = (row["stream_int8"][one]["p50_ms"],
                                                            row["stream_int8"][one]["p99_ms"])
    if compile:
        row["stream_compiled_int8"] = {str(nt): bench_stream(est, meas, stamps, frames, nt, compile=True,
                                                             weights="int8") for nt in threads}
        comp = row["stream_compiled_int8"][one]
        if comp.get("compiled"):
            row["stream_compiled_int8_p50_ms"], row["stream_compiled_int8_p99_ms"] = comp["p50_ms"], comp["p99_ms"]
    ref = StreamingEstimator(est, threads=max(threads)).run_offline(off, stamps[:offline_frames], chunk=chunk)
    q = StreamingEstimator(est, threads=max(threads), weights="int8").run_offline(off, stamps[:offline_frames],
                                                                                    chunk=chunk)
    both = ref.valid & q.valid
    d = ((q.joints - ref.joints)[both].norm(dim=-1) * 1e3).flatten().double()
    row["int8_joint_diff_mm"] = ({"mean": round(float(d.mean()), 4), "p99": round(float(d.quantile(0.99)), 4),
                                  "max": round(float(d.max()), 4)} if d.numel() else None)


def format_table(result: dict[str, Any]) -> str:
    """A text table of :func:`run_models_bench`'s result."""
    threads = result["threads"]
    lines = [f"Estimator inference, float32 CPU (torch {result['torch']}, {result['cpus']} CPUs, load average "
             f"{result['load_average_before'][0]:.2f} -> {result['load_average_after'][0]:.2f}); "
             f"streaming over {result['frames']} frames at batch 1 with the shape held (after the "
             f"{BENCH_SHAPE_WARMUP_S:g} s shape warm-up of the stream, timed apart), offline over "
             f"{result['offline_frames']} frames", ""]
    for r in result["rows"]:
        lines.append(f"{r['model']}: {r['kind']}, {r['sensors']} sensors, N={r['lgd_iterations']}, "
                     f"{r['parameters']:,} parameters ({r['weights']}; {r['source']})")
        for nt in threads:
            s = r["stream"][str(nt)]
            o = r["offline"][str(nt)]
            lines.append(f"  {nt} thread{'s' if nt > 1 else ' '}  stream p50 {s['p50_ms']:7.2f} ms  p99 {s['p99_ms']:7.2f} ms  "
                         f"max {s['max_ms']:7.2f} ms   offline {o['fps']:9.1f} frames/s   (thread CPU p50 "
                         f"{s['cpu_p50_ms']:.2f} / p99 {s['cpu_p99_ms']:.2f} ms; shape warm-up p50 "
                         f"{s['warmup_p50_ms']:.2f} / p99 {s['warmup_p99_ms']:.2f} ms)")
        for nt, comp in (r.get("stream_compiled") or {}).items():
            lines.append(f"  {nt} thread{'s' if int(nt) > 1 else ' '}  compiled p50 {comp['p50_ms']:5.2f} ms  p99 "
                         f"{comp['p99_ms']:7.2f} ms  max {comp['max_ms']:7.2f} ms   (torch.compile "
                         f"{comp['compile_seconds']:.0f} s; thread CPU p50 {comp['cpu_p50_ms']:.2f} / p99 "
                         f"{comp['cpu_p99_ms']:.2f} ms; shape warm-up p50 {comp['warmup_p50_ms']:.2f} / p99 "
                         f"{comp['warmup_p99_ms']:.2f} ms)" if comp.get("compiled")
                         else "  compiled: torch.compile failed (see the log)")
        for key, what in (("stream_int8", "int8 weights"), ("stream_compiled_int8", "compiled, int8")):
            for nt, s8 in (r.get(key) or {}).items():
                lines.append(f"  {nt} thread{'s' if int(nt) > 1 else ' '}  {what}: p50 {s8['p50_ms']:5.2f} ms  p99 "
                             f"{s8['p99_ms']:7.2f} ms  max {s8['max_ms']:7.2f} ms  (shape warm-up p50 "
                             f"{s8['warmup_p50_ms']:.2f} / p99 {s8['warmup_p99_ms']:.2f} ms)" if s8.get("compiled", True)
                             else f"  {what}: torch.compile failed (see the log)")
        for key, what in (("stream_fill", ""), ("stream_compiled_fill", "compiled, ")):
            for nt, sf in (r.get(key) or {}).items():
                lines.append(f"  {nt} thread{'s' if int(nt) > 1 else ' '}  {what}with {r['fill_in']} filling in "
                             f"{FILL_BENCH_MISSING}: p50 {sf['p50_ms']:5.2f} ms  p99 {sf['p99_ms']:7.2f} ms  max "
                             f"{sf['max_ms']:7.2f} ms  ({sf['filled_frames']} of {sf['frames']} frames filled)"
                             if sf.get("compiled", True) else f"  {what}fill-in: torch.compile failed (see the log)")
        if r.get("int8_joint_diff_mm"):
            d = r["int8_joint_diff_mm"]
            lines.append(f"  int8 joints vs float32 (offline recording): mean {d['mean']:.2f} mm, p99 {d['p99']:.2f} mm, "
                         f"max {d['max']:.2f} mm")
        if "reference_style_offline_fps" in r:
            rs = r["reference_style_stream"]
            lines.append(f"  reference-style (full mesh + autograd, {REFERENCE_CHUNK}-frame chunks): offline "
                         f"{r['reference_style_offline_fps']:.1f} frames/s ({r['offline_threads']} threads), stream p50 "
                         f"{rs['p50_ms']:.1f} ms p99 {rs['p99_ms']:.1f} ms (1 thread); speedup {r['speedup']:.1f}x")
        lines.append(f"  peak RSS {r['peak_rss_mb']:.0f} MB" + (f" (reference-style {r['reference_style_peak_rss_mb']:.0f} MB)"
                                                            if "reference_style_peak_rss_mb" in r else ""))
        lines.append("")
    return "\n".join(lines).rstrip()


__all__ = ["DEFAULT_MODELS", "default_models", "run_models_bench", "format_table", "resolve_model", "synthetic_recording",
           "reference_style_estimator", "FullMeshRenderer"]
