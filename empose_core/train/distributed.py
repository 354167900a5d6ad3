"""torchrun / DistributedDataParallel support for ``empose train``.

Launch with ``torchrun --nproc_per_node K -m empose_core.cli.main train --config NAME ...`` (or
``empose train`` under any launcher that sets ``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR`` and ``MASTER_PORT``). With ``WORLD_SIZE`` > 1:

* the process group is initialised with ``gloo`` on the CPU and ``nccl`` on CUDA devices
  (device ``cuda:LOCAL_RANK``);
* the network is wrapped in ``DistributedDataParallel`` (gradients are averaged over the ranks);
* every rank draws its own data stream (``TrainingWindows(rank=RANK)``), so the global batch is
  the per-rank batch times the world size (``train.global_batch`` sets the global batch instead);
* only rank 0 writes logs and checkpoints; the per-rank RNG and data-stream states are gathered to
  rank 0 for resumable checkpoints.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from empose_core.errors import InputError


@dataclass
class DistContext:
    """Where this process sits in a (possibly single-process) run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise InputError(f"environment variable {name}={raw!r} is not an integer") from None


def resolve_device(device: str, local_rank: int = 0) -> torch.device:
    """'auto' -> ``cuda:LOCAL_RANK`` if CUDA is available, else cpu; 'cuda' -> ``cuda:LOCAL_RANK``."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        device = f"cuda:{local_rank}"
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise InputError(f"train.device {device!r} is not a torch device (use auto, cpu, cuda or cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"train.device {device!r}: CUDA is not available on this machine")
    return dev


def setup_distributed(device: str = "auto") -> DistContext:
    """Read the launcher's environment and, for ``WORLD_SIZE`` > 1, initialise the process group.

    Returns a single-process :class:`DistContext` when ``WORLD_SIZE`` is unset or 1.
    """
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local = _env_int("LOCAL_RANK", rank)
    dev = resolve_device(device, local if world > 1 else 0)
    if world <= 1:
        return DistContext(0, 1, 0, dev, None)
    import torch.distributed as dist

    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        for key in ("MASTER_ADDR", "MASTER_PORT"):
            if key not in os.environ:
                raise InputError(f"WORLD_SIZE={world} but {key} is not set (launch with torchrun)")
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
    return DistContext(rank, world, local, dev, backend)


def wrap_model(net: nn.Module, ctx: DistContext, sync_batchnorm: bool = False) -> nn.Module | None:
    """``DistributedDataParallel(net)`` for a multi-process run, else None.

    ``sync_batchnorm`` converts BatchNorm layers to SyncBatchNorm (CUDA only) so that the
    statistics are those of the global batch.
    """
    if not ctx.enabled:
        return None
    from torch.nn.parallel import DistributedDataParallel

    if sync_batchnorm:
        if ctx.device.type != "cuda":
            raise InputError("train.sync_batchnorm needs CUDA devices (SyncBatchNorm has no CPU implementation)")
        net = nn.SyncBatchNorm.convert_sync_batchnorm(net)
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(net, device_ids=ids)


def all_reduce_mean(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """Mean of scalar ``values`` over the ranks (identity in a single process); all ranks must call."""
    if not ctx.enabled or not values:
        return values
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    t /= ctx.world_size
    return {k: float(v) for k, v in zip(keys, t.tolist())}


def gather_objects(obj: Any, ctx: DistContext) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (``[obj]`` in a single process)."""
    if not ctx.enabled:
        return [obj]
    import torch.distributed as dist

    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any, ctx: DistContext) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not ctx.enabled:
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        import torch.distributed as dist

        dist.barrier()


def cleanup(ctx: DistContext) -> None:
    """Destroy the process group (if this run created one)."""
    if ctx.enabled:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()
