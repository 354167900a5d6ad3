"""Benchmark of the body-model skinning (``empose bench lbs``).

What is measured: wall-clock time of one call of :class:`~empose_core.bodymodel.BodyModel`, float32
on the CPU, for

* ``full``: the whole mesh (``bm(pose, betas, trans)``, vertices + joints),
* ``joints``: joints only (``bm.forward_joints``),
* ``subset12``: 12 vertices spread over the body (``bm.vertex_subset(ids)``; one vertex per
  EM-POSE tracker site, see :func:`site_vertex_ids`),

each as ``forward`` (under ``torch.no_grad``) and ``forward+backward`` (gradients of the sum of
the outputs with respect to pose and betas), at batch sizes 1 and 256, on 1 and 2 threads
(``torch.set_num_threads``). Inputs: all J joints posed (axis-angle ~ N(0, 0.3 rad)), all
num_betas betas ~ N(0, 1), a translation; fixed seed. Each number is the median over ``repeat``
timed calls after ``warmup`` untimed ones. ``ratios`` gives full / subset12 forward time at B=256
per thread count: the saving of evaluating only the tracker sites.

Timings depend on the machine and its load (run on an idle machine); they are reported, never
asserted.
"""
from __future__ import annotations

import platform
import statistics
import time
from typing import Any, Callable, Sequence

import numpy as np
import torch

from empose_core.bodymodel import BodyModel, BodyModelData
from empose_core.errors import InputError

CASES: tuple[str, ...] = ("full", "joints", "subset12")
MODES: tuple[str, ...] = ("forward", "forward+backward")


def site_vertex_ids(data: BodyModelData) -> list[int]:
    """The 12 EM tracker site vertices of this model (``empose_core.sensors.site_table``)."""
    from empose_core.sensors.sites import site_table

    return [int(v) for v in site_table(data, "12").vertex_ids]


def _median_ms(fn: Callable[[], Any], repeat: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def run_lbs_bench(data: BodyModelData, repeat: int = 5, warmup: int = 1, batch_sizes: Sequence[int] = (1, 256),
                  threads: Sequence[int] = (1, 2), num_betas: int | None = None, seed: int = 0) -> dict[str, Any]:
    """Time the skinning cases (module docstring) on ``data``.

    Args:
        data: the body model; repeat / warmup: timed and untimed calls per number.
        batch_sizes, threads: the grid; num_betas: betas used (None = all of the file).

    Returns:
        A JSON-ready dict: ``model`` (name, type, vertices, joints, betas, posedirs), ``torch``,
        ``repeat``, ``rows`` (case, mode, batch, threads, median_ms), ``ratios`` (threads ->
        full / subset12 forward time at the largest batch) and ``subset_vertex_ids``.
    """
    if repeat < 1 or warmup < 0:
        raise InputError(f"repeat: must be >= 1 (got {repeat}); warmup >= 0 (got {warmup})")
    bm = BodyModel(data, num_betas=num_betas, dtype=torch.float32)
    ids = site_vertex_ids(data)
    sub = bm.vertex_subset(ids)
    gen = torch.Generator().manual_seed(seed)
    evaluators: dict[str, Callable[..., Any]] = {"full": bm, "joints": bm.forward_joints, "subset12": sub}

    def call(case: str, mode: str, pose: torch.Tensor, betas: torch.Tensor, trans: torch.Tensor) -> Callable[[], Any]:
        f = evaluators[case]
        if mode == "forward":
            def run() -> None:
                with torch.no_grad():
                    f(pose, betas, trans)
        else:
            def run() -> None:
                p, b = pose.detach().requires_grad_(True), betas.detach().requires_grad_(True)
                out = f(p, b, trans)
                loss = out.joints.sum() + (out.vertices.sum() if out.vertices is not None else 0.0)
                loss.backward()
        return run

    rows = []
    old_threads = torch.get_num_threads()
    try:
        for nt in threads:
            torch.set_num_threads(int(nt))
            for bsz in batch_sizes:
                pose = 0.3 * torch.randn(bsz, bm.num_joints, 3, generator=gen)
                betas = torch.randn(bsz, bm.num_betas, generator=gen)
                trans = torch.randn(bsz, 3, generator=gen)
                for case in CASES:
                    for mode in MODES:
                        ms = _median_ms(call(case, mode, pose, betas, trans), repeat, warmup)
                        rows.append({"case": case, "mode": mode, "batch": int(bsz), "threads": int(nt),
                                     "median_ms": round(ms, 4)})
    finally:
        torch.set_num_threads(old_threads)

    big = max(batch_sizes)
    ratios = {}
    for nt in threads:
        t = {r["case"]: r["median_ms"] for r in rows
             if r["threads"] == nt and r["batch"] == big and r["mode"] == "forward"}
        ratios[str(nt)] = round(t["full"] / max(t["subset12"], 1e-9), 2)
    return {
        "suite": "lbs",
        "model": {"name": data.name, "type": data.model_type, "vertices": data.num_vertices,
                  "joints": data.num_joints, "betas": bm.num_betas, "posedirs": data.has_posedirs,
                  "source": data.source},
        "torch": torch.__version__, "python": platform.python_version(), "dtype": "float32",
        "repeat": repeat, "warmup": warmup, "rows": rows,
        "ratios": {"batch": big, "full_over_subset12_forward": ratios},
        "subset_vertex_ids": ids,
    }


def format_table(result: dict[str, Any]) -> str:
    """A text table of :func:`run_lbs_bench`'s result (one row per case/mode/batch, one column per thread count)."""
    m = result["model"]
    threads = sorted({r["threads"] for r in result["rows"]})
    head = [f"LBS timings, median of {result['repeat']} after {result['warmup']} warm-up "
            f"({result['dtype']}, torch {result['torch']})",
            f"model: {m['name']} ({m['type']}, {m['vertices']} vertices, {m['joints']} joints, {m['betas']} betas, "
            f"posedirs {'nonzero' if m['posedirs'] else 'zero'})", ""]
    cols = ["case", "mode", "batch"] + [f"{t} thr [ms]" for t in threads]
    table: dict[tuple[str, str, int], dict[int, float]] = {}
    for r in result["rows"]:
        table.setdefault((r["case"], r["mode"], r["batch"]), {})[r["threads"]] = r["median_ms"]
    lines = [[c, md, str(b)] + [f"{v[t]:.3f}" if t in v else "-" for t in threads]
             for (c, md, b), v in table.items()]
    widths = [max(len(x) for x in col) for col in zip(cols, *lines)]

    def fmt(row: list[str]) -> str:  # text columns left-aligned, numbers right-aligned
        return "  ".join(x.ljust(w) if i < 2 else x.rjust(w) for i, (x, w) in enumerate(zip(row, widths)))

    out = head + [fmt(cols), fmt(["-" * w for w in widths])] + [fmt(row) for row in lines]
    rat = result["ratios"]
    out += ["", f"full / subset12 forward at B={rat['batch']}: "
            + ", ".join(f"{v:.1f}x ({t} thr)" for t, v in rat["full_over_subset12_forward"].items())]
    return "\n".join(out)
