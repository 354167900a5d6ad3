"""Benchmark of the training data pipeline (``empose bench data``).

What is measured: training windows per second produced by :class:`~empose_core.data.windows.WindowSynthesizer`
(motion pool -> virtual sensors with offset augmentation -> EM noise -> normalisation -> FK targets),
in-process on one thread, and through ``make_loader`` with 1 and 2 worker processes (the loader a
training run uses). The generated-motion pool is filled before timing starts; clip refreshes that
happen during timing are included. Reported, never asserted.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import torch


def _rate(it, n: int) -> float:
    next(it)  # warm-up (worker start, first clip pool)
    t0 = time.perf_counter()
    for _ in range(n):
        next(it)
    return n / (time.perf_counter() - t0)


def run_data_bench(batches: int = 20, window: int = 32, batch_size: int = 12, noise: str = "default",
                   normalisation: str = "deploy", workers=(0, 1, 2)) -> dict[str, Any]:
    from empose_core.data.windows import DataConfig, WindowSynthesizer, make_loader

    cfg = DataConfig(window=window, batch_size=batch_size, noise=noise, normalisation=normalisation)
    rows = []
    for w in workers:
        if w == 0:
            old = torch.get_num_threads()
            torch.set_num_threads(1)
            synth = WindowSynthesizer(cfg)
            it = iter(synth.batch, None)
            rate = _rate(it, batches)
            torch.set_num_threads(old)
            label = "in-process, 1 thread"
        else:
            it = iter(make_loader(replace(cfg, num_workers=w)))
            rate = _rate(it, batches)
            del it
            label = f"DataLoader, {w} worker{'s' if w > 1 else ''}"
        rows.append({"setup": label, "workers": w, "batches_per_s": rate, "windows_per_s": rate * batch_size,
                     "frames_per_s": rate * batch_size * window})
    return {"suite": "data", "window": window, "batch_size": batch_size, "noise": noise,
            "normalisation": normalisation, "batches": batches, "rows": rows,
            "torch": torch.__version__}


def format_table(result: dict[str, Any]) -> str:
    lines = [f"Training-window throughput: window {result['window']}, batch {result['batch_size']}, "
             f"noise '{result['noise']}', {result['normalisation']} normalisation, {result['batches']} batches",
             "", f"{'setup':<24} {'windows/s':>10} {'frames/s':>10}", f"{'-' * 24} {'-' * 10} {'-' * 10}"]
    for r in result["rows"]:
        lines.append(f"{r['setup']:<24} {r['windows_per_s']:>10.1f} {r['frames_per_s']:>10.0f}")
    return "\n".join(lines)
