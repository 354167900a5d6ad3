"""Benchmark of training throughput (``empose bench train [--config lgd_rnn_12]``).

What is measured, for one experiment config (default ``lgd_rnn_12``: batch 12 x 32 frames, N = 4
LGD steps, 12 sensors), float32:

* ``loader``: batches per second out of the training DataLoader alone (``make_loader`` with the
  config's ``data.num_workers``; virtual sensors, offset augmentation, the config's noise
  profile, normalisation, FK targets), i.e. windows per second the data pipeline can feed;
* ``train``: optimiser steps per second of the real loop body (next batch from the loader ->
  forward -> loss -> backward -> Adam step), and the frames per second that makes
  (steps/s x batch x window);
* ``compute``: the same step on one fixed batch (no data loading), to see whether training is
  data-bound.

Each number is ``steps`` timed iterations after ``warmup`` untimed ones (worker start-up and the
first motion pool are excluded). Timings depend on the machine and its load; they are reported,
never asserted.
"""
from __future__ import annotations

import platform
import time
from typing import Any

import torch


def _timed(fn, n: int, sync) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    sync()
    return time.perf_counter() - t0


def run_train_bench(config: str = "lgd_rnn_12", steps: int = 5, warmup: int = 2, device: str = "auto",
                    overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Time the loader, the training step and the compute-only step (module docstring)."""
    from empose_core.data.windows import make_loader
    from empose_core.models import build_estimator, estimator_loss
    from empose_core.train.distributed import resolve_device
    from empose_core.train.trainer import load_experiment_config, seed_everything, training_data

    cfg = load_experiment_config(config, overrides)
    dev = resolve_device(device)
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    data_cfg, clips, global_batch = training_data(cfg, 1)
    window = data_cfg.window
    seed_everything(cfg.train.seed)

    loader_it = iter(make_loader(data_cfg, clips=clips))
    for _ in range(warmup):
        next(loader_it)
    t_loader = _timed(lambda: next(loader_it), steps, lambda: None)
    del loader_it

    est = build_estimator(cfg.model, device=dev)
    est.train()
    opt = torch.optim.Adam(est.net.parameters(), lr=cfg.train.lr)

    def step(batch):
        batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)}
        opt.zero_grad(set_to_none=True)
        loss = estimator_loss(est, est(batch), batch, cfg.loss)["total"]
        loss.backward()
        opt.step()

    train_it = iter(make_loader(data_cfg, clips=clips))
    for _ in range(warmup):
        step(next(train_it))
    sync()
    t_train = _timed(lambda: step(next(train_it)), steps, sync)
    fixed = next(train_it)
    del train_it
    t_compute = _timed(lambda: step(fixed), steps, sync)

    def row(name: str, seconds: float) -> dict[str, Any]:
        rate = steps / seconds
        return {"case": name, "steps_per_s": rate, "ms_per_step": 1e3 / rate, "windows_per_s": rate * global_batch,
                "frames_per_s": rate * global_batch * window}

    return {
        "suite": "train", "config": config, "kind": cfg.model.kind, "sensors": cfg.model.sensors,
        "parameters": est.num_parameters, "batch": global_batch, "window": window,
        "lgd_iterations": cfg.model.num_iterations if cfg.model.is_lgd else None,
        "noise": str(data_cfg.noise), "num_workers": data_cfg.num_workers, "source": data_cfg.source,
        "device": str(dev), "threads": torch.get_num_threads(), "steps": steps, "warmup": warmup,
        "torch": torch.__version__, "machine": platform.machine(),
        "rows": [row("loader", t_loader), row("train", t_train), row("compute", t_compute)],
    }


def format_table(result: dict[str, Any]) -> str:
    lines = [f"Training throughput: {result['config']} ({result['kind']}, {result['sensors']} sensors, "
             f"{result['parameters']:,} parameters), batch {result['batch']} x {result['window']} frames, "
             f"noise '{result['noise']}', {result['num_workers']} loader worker(s), {result['device']}, "
             f"{result['threads']} threads, {result['steps']} timed steps after {result['warmup']}",
             "", f"{'case':<9} {'steps/s':>9} {'ms/step':>9} {'windows/s':>10} {'frames/s':>10}",
             f"{'-' * 9} {'-' * 9} {'-' * 9} {'-' * 10} {'-' * 10}"]
    notes = {"loader": "  (data loader alone: batches/s)", "train": "  (loader + forward + backward + Adam)",
             "compute": "  (fixed batch, no data loading)"}
    for r in result["rows"]:
        lines.append(f"{r['case']:<9} {r['steps_per_s']:>9.3f} {r['ms_per_step']:>9.1f} {r['windows_per_s']:>10.1f} "
                     f"{r['frames_per_s']:>10.0f}{notes.get(r['case'], '')}")
    return "\n".join(lines)


__all__ = ["run_train_bench", "format_table"]
