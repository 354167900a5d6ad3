"""DistributedDataParallel training on the CPU (gloo, 2 processes on 127.0.0.1).

The equivalence check: 2 ranks x B windows with DDP give the same weights as one process that
sees the same 2B windows in one batch. This holds because every loss term is a mean over the
windows of per-window values (gradient averaging over equal rank batches = gradient of the global
mean), the LSTM and the LGD steps are per window/frame, and Adam is element-wise. BatchNorm would
break it (its training-mode statistics are per rank batch: that is a different function of the
data), so the test config sets ``model.batch_norm: false``; on GPUs ``train.sync_batchnorm``
restores global-batch statistics. Dropout is 0 in the smoke config (each rank draws its own masks).
"""
import json
import os
import socket

import pytest
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file

from empose_core.data.windows import TrainingWindows
from empose_core.errors import InputError
from empose_core.models import build_estimator, estimator_loss
from empose_core.train.distributed import (DistContext, all_reduce_mean, gather_objects, setup_distributed,
                                           wrap_model)
from empose_core.train.trainer import load_experiment_config, seed_everything, train, training_data

from test_train import make_motion_dir

STEPS = 3


def _overrides(motion_dir):
    return {"data": {"source": str(motion_dir), "batch_size": 2, "num_workers": 0}, "val": {"source": "none"},
            "model": {"batch_norm": False}, "train": {"steps": STEPS, "progress": False, "seed": 3,
                                                      "checkpoint_every": 100}}


def _worker(rank, world, port, out, motion_dir):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    cfg = load_experiment_config("lgd_rnn_6_smoke", _overrides(motion_dir))
    summary = train(cfg, os.path.join(out, f"rank{rank}"), log=lambda m: None)
    with open(os.path.join(out, f"summary{rank}.json"), "w") as fh:
        json.dump(summary, fh)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_ranks_match_one_process_with_the_global_batch(tmp_path):
    motion_dir = make_motion_dir(tmp_path / "motion")
    out = tmp_path / "ddp"
    out.mkdir()
    mp.spawn(_worker, args=(2, _free_port(), str(out), str(motion_dir)), nprocs=2, join=True)
    s0, s1 = (json.loads((out / f"summary{r}.json").read_text()) for r in (0, 1))
    assert s0["world_size"] == s1["world_size"] == 2 and s0["steps"] == STEPS
    assert s0["weights_sha256"] == s1["weights_sha256"]  # the ranks stay in sync
    assert (out / "rank0" / "log.csv").is_file() and (out / "rank0" / "checkpoints" / "last").is_dir()
    assert not (out / "rank1").exists()  # only rank 0 writes

    # one process, the same 2 x B windows per step in one batch (rank 0's then rank 1's stream)
    cfg = load_experiment_config("lgd_rnn_6_smoke", _overrides(motion_dir))
    dcfg, clips, global_batch = training_data(cfg, world_size=2)
    assert global_batch == 4 and dcfg.batch_size == 2
    seed_everything(cfg.train.seed)
    est = build_estimator(cfg.model).train()
    opt = torch.optim.Adam(est.net.parameters(), lr=cfg.train.lr, betas=tuple(cfg.train.adam_betas))
    init = {k: v.clone() for k, v in est.state_dict().items()}
    streams = [iter(TrainingWindows(dcfg, rank=r, clips=clips)) for r in (0, 1)]
    for _ in range(STEPS):
        parts = [next(s) for s in streams]
        batch = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        opt.zero_grad()
        estimator_loss(est, est(batch), batch, cfg.loss)["total"].backward()
        opt.step()
    ddp = load_file(out / "rank0" / "checkpoints" / "last" / "model.safetensors")
    ref = est.state_dict()
    moved = max(float((ref[k] - init[k]).abs().max()) for k in ref)
    diff = max(float((ddp[k] - ref[k]).abs().max()) for k in ref)
    assert moved > 1e-3  # training changed the weights ...
    assert diff < 1e-5   # ... identically up to float32 summation order


def test_single_process_context_is_a_no_op(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    ctx = setup_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.enabled, ctx.is_main) == (0, 1, False, True)
    assert wrap_model(torch.nn.Linear(2, 2), ctx) is None
    assert all_reduce_mean({"a": 1.5}, ctx) == {"a": 1.5}
    assert gather_objects({"x": 1}, ctx) == [{"x": 1}]


def test_distributed_errors(monkeypatch, tmp_path):
    monkeypatch.setenv("WORLD_SIZE", "x")
    with pytest.raises(InputError, match="WORLD_SIZE"):
        setup_distributed("cpu")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("MASTER_ADDR", raising=False)
    monkeypatch.delenv("MASTER_PORT", raising=False)
    with pytest.raises(InputError, match="MASTER_ADDR"):
        setup_distributed("cpu")
    cfg = load_experiment_config("lgd_rnn_6_smoke", {"train": {"global_batch": 5}})
    with pytest.raises(InputError, match="global_batch=5 is not divisible"):
        training_data(cfg, world_size=2)
    with pytest.raises(InputError, match="SyncBatchNorm"):
        wrap_model(torch.nn.Linear(2, 2), DistContext(0, 2), sync_batchnorm=True)
