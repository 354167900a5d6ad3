"""Experiment configs and the training loop behind ``empose train``.

An experiment config (YAML; named ones live in ``empose_core/configs/<name>.yaml``) has five
sections, each a dataclass with the defaults: ``model`` (:class:`~empose_core.models.config.ModelConfig`),
``data`` (:class:`~empose_core.data.windows.DataConfig`), ``loss``
(:class:`~empose_core.models.losses.LossConfig`), ``train`` (:class:`TrainConfig`) and ``val``
(:class:`ValConfig`). A YAML file may start with ``extends: NAME_OR_PATH`` and then only lists
what it changes. ``data.normalisation`` is not set in YAML: it always follows
``model.normalisation`` (one source).

The loop (:func:`train`):

* seeds Python's ``random``, numpy's global RNG and torch (CPU and CUDA) from ``train.seed``; the
  data stream is seeded from (``train.seed``, ``data.seed``, rank, worker) (see
  :mod:`empose_core.data.windows`);
* Adam over the network's parameters, constant learning rate (as the reference), optional
  gradient clipping;
* a tqdm progress bar (loss, steps/s, ETA), ``log.csv`` (one row per ``log_every`` steps and per
  validation), TensorBoard event files under ``tensorboard/`` when ``torch.utils.tensorboard``
  is importable (skipped silently otherwise);
* validation every ``val_every`` steps on held-out data only (:class:`ValConfig`): a fixed set
  of windows made once at the start, never the test set;
* checkpoints: ``checkpoints/last`` (every ``checkpoint_every`` steps and at the end, resumable:
  optimizer, step, RNG and data-stream states of every rank) and ``checkpoints/best`` (lowest
  validation ``train.best_metric``);
* resume (``resume=DIR``) continues bit-exactly: same weights, optimizer state, RNG states and
  data-stream states, so N steps + resume + M steps gives the weights of N + M steps (on the same
  machine, thread count and number of data workers);
* torchrun / DDP: see :mod:`empose_core.train.distributed`.
"""
from __future__ import annotations

import csv
import hashlib
import math
import random
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from empose_core.config import from_dict, load_yaml, merge, to_dict
from empose_core.data.windows import DataConfig, WindowSynthesizer, load_motion_clips, make_loader
from empose_core.errors import InputError, ModelFileError
from empose_core.models.checkpoint import (check_architecture, load_checkpoint, load_train_state,
                                           read_checkpoint_config, resolve_checkpoint, save_checkpoint)
from empose_core.models.config import ModelConfig
from empose_core.models.estimator import Estimator, build_estimator
from empose_core.models.losses import LossConfig, estimator_loss, mpjpe_sums
from empose_core.train.distributed import (DistContext, all_reduce_mean, cleanup, gather_objects, setup_distributed,
                                           wrap_model)

#: Named configs: ``empose_core/configs/<name>.yaml`` (package data).
CONFIG_DIR: Path = Path(__file__).resolve().parent.parent / "configs"
#: Steps per "epoch" on generated motion (an infinite stream has no natural epoch).
GENERATED_STEPS_PER_EPOCH = 1000
LOG_COLUMNS = ("step", "epoch", "split", "loss", "pose", "shape", "fk", "recon", "leaked_recon", "pose_root",
               "mpjpe_mm", "lr", "steps_per_s", "frames_per_s", "elapsed_s")


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping (YAML section ``train:``)."""

    steps: int = 0                  # total optimiser steps; 0 = epochs * steps_per_epoch
    epochs: float = 50.0
    steps_per_epoch: int = 0        # 0 = derived: file sources frames / (window * global batch), generated 1000
    lr: float = 5e-4
    adam_betas: tuple[float, ...] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float = 0.0          # max gradient norm; 0 = off (reference)
    seed: int = 0
    log_every: int = 25
    val_every: int = 700
    checkpoint_every: int = 1000
    threads: int = 0                # torch.set_num_threads; 0 = leave torch's default
    device: str = "auto"            # auto | cpu | cuda | cuda:N
    progress: bool = True
    global_batch: int = 0           # 0 = data.batch_size per rank; else split over the ranks
    sync_batchnorm: bool = False    # DDP on CUDA: BatchNorm statistics over the global batch
    best_metric: str = "loss"       # validation value that selects checkpoints/best: loss | mpjpe_mm
    save_dtype: str = "float32"     # float32 | float16 (checkpoints/best only; last stays float32)
    init_from: str = ""             # a checkpoint of the same architecture to start from (fine-tuning; a new run)

    def __post_init__(self) -> None:
        if self.steps < 0 or self.epochs < 0 or self.steps_per_epoch < 0:
            raise InputError("train.steps, train.epochs and train.steps_per_epoch must be >= 0")
        if self.lr <= 0:
            raise InputError(f"train.lr must be positive, got {self.lr}")
        if len(self.adam_betas) != 2:
            raise InputError(f"train.adam_betas must be two numbers, got {list(self.adam_betas)}")
        for key in ("log_every", "val_every", "checkpoint_every"):
            if getattr(self, key) < 1:
                raise InputError(f"train.{key} must be >= 1, got {getattr(self, key)}")
        if self.best_metric not in ("loss", "mpjpe_mm"):
            raise InputError(f"train.best_metric must be 'loss' or 'mpjpe_mm', got {self.best_metric!r}")
        if self.save_dtype not in ("float32", "float16"):
            raise InputError(f"train.save_dtype must be 'float32' or 'float16', got {self.save_dtype!r}")


@dataclass
class ValConfig:
    """Validation data (YAML section ``val:``): held-out data only, never the test set.

    * ``source: generated`` (default): generated motion with seed ``seed`` and synthetic offsets
      subjects disjoint from the training pool (``offset_subject_base`` moved by 1,000,000);
    * ``source: DIR``: an EM-POSE-format directory; only the subjects in ``subjects`` are used
      (virtual sensors of their reference motion), and they are excluded from training when the
      training source is the same directory. List held-out *training* subjects here, not the
      subjects you evaluate on;
    * ``source: none``: no validation (``checkpoints/best`` is then not written).
    """

    source: str = "generated"
    subjects: tuple[str, ...] = ()
    batches: int = 8
    batch_size: int = 0             # 0 = the per-rank training batch size
    seed: int = 1_000_003
    noise: str = ""                 # '' = the training noise

    def __post_init__(self) -> None:
        if self.batches < 1:
            raise InputError(f"val.batches must be >= 1, got {self.batches}")
        if self.source not in ("generated", "none") and not self.subjects:
            raise InputError(f"val.source {self.source!r} is a directory: val.subjects must list the held-out "
                             "subjects to validate on")


@dataclass
class ExperimentConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    val: ValConfig = field(default_factory=ValConfig)


# ------------------------------------------------------------------------------------------------
# config files


def config_names() -> list[str]:
    """Names of the shipped experiment configs."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def _config_path(name_or_path: str, base_dir: Path | None = None) -> Path:
    p = Path(name_or_path).expanduser()
    if p.suffix in (".yaml", ".yml"):
        if not p.is_absolute() and base_dir is not None and not p.is_file():
            p = base_dir / p
        if not p.is_file():
            raise InputError(f"config file {p} does not exist")
        return p
    named = CONFIG_DIR / f"{name_or_path}.yaml"
    if named.is_file():
        return named
    raise InputError(f"config {name_or_path!r}: not a .yaml file and not a shipped config; shipped: "
                     f"{', '.join(config_names())}")


def load_config_dict(name_or_path: str, _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The raw (merged) dict of a config name or YAML file, with ``extends`` resolved."""
    path = _config_path(name_or_path, Path(_seen[-1]).parent if _seen else None)
    if str(path) in _seen:
        raise InputError(f"config {path}: 'extends' loops back to itself")
    raw = load_yaml(path)
    base = raw.pop("extends", None)
    if base is not None:
        raw = merge(load_config_dict(str(base), _seen + (str(path),)), raw)
    return raw


def experiment_from_dict(raw: dict[str, Any]) -> ExperimentConfig:
    """Validate a raw config dict (e.g. YAML + ``--set`` overrides) into an :class:`ExperimentConfig`."""
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    raw.pop("extends", None)
    model_norm = (raw.get("model") or {}).get("normalisation", ModelConfig.normalisation)
    data = raw.setdefault("data", {}) or {}
    if "normalisation" in data and data["normalisation"] != model_norm:
        raise InputError(f"data.normalisation ({data['normalisation']!r}) differs from model.normalisation "
                         f"({model_norm!r}); set model.normalisation only")
    data["normalisation"] = model_norm
    raw["data"] = data
    return from_dict(ExperimentConfig, raw)


def load_experiment_config(name_or_path: str, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """A named config or YAML file, with ``overrides`` (nested dict, see ``config.parse_overrides``)."""
    return experiment_from_dict(merge(load_config_dict(name_or_path), overrides or {}))


# ------------------------------------------------------------------------------------------------
# helpers


def seed_everything(seed: int) -> None:
    """Seed Python's random, numpy's global RNG and torch (CPU and all CUDA devices)."""
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def rng_states(device: torch.device) -> dict[str, Any]:
    st = np.random.get_state()
    out = {"python": random.getstate(), "numpy": [st[0], [int(v) for v in st[1]], int(st[2]), int(st[3]),
                                                  float(st[4])],
           "torch": torch.get_rng_state()}
    if device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def set_rng_states(states: dict[str, Any], device: torch.device) -> None:
    py = states["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = states["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(states["torch"])
    if device.type == "cuda" and "cuda" in states:
        torch.cuda.set_rng_state(states["cuda"], device)


def weights_digest(module: torch.nn.Module) -> str:
    """sha256 over the state_dict tensors (sorted keys): equal on all ranks of a healthy DDP run."""
    h = hashlib.sha256()
    for k, v in sorted(module.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes() if v.dim() else
                 v.detach().cpu().reshape(1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def data_seed(train_seed: int, data_seed_: int) -> int:
    return int(np.random.SeedSequence([int(train_seed), int(data_seed_)]).generate_state(1)[0] % (2 ** 31))


def ik_mapper(cfg: "ExperimentConfig", device: torch.device) -> Estimator | None:
    """The frozen joint mapper of ``data.ik_mapper`` (IK training on its outputs), or None."""
    path = cfg.data.ik_mapper
    if not path:
        return None
    if cfg.model.kind != "lgd_ik":
        raise InputError(f"data.ik_mapper is for an lgd_ik model (the two-stage IK), not {cfg.model.kind}")
    mapper, _ = load_checkpoint(path, device=device)
    if mapper.cfg.kind != "joint_mapper":
        raise InputError(f"data.ik_mapper: {path} is a {mapper.cfg.kind} checkpoint, not a joint_mapper")
    if mapper.cfg.normalisation != cfg.data.normalisation or mapper.cfg.sensors != cfg.model.sensors:
        raise InputError(f"data.ik_mapper: {path} uses {mapper.cfg.normalisation} normalisation and "
                         f"{mapper.cfg.sensors} sensors; the IK run {cfg.data.normalisation} and {cfg.model.sensors}")
    mapper.eval()
    for p in mapper.parameters():
        p.requires_grad_(False)
    return mapper


def with_mapper_inputs(mapper: Estimator, batch: dict[str, Any]) -> dict[str, Any]:
    """``batch`` with ``ik_joints`` / ``ik_rotations`` replaced by the joint mapper's outputs on its
    (noisy) sensors: the IK then trains on the errors it will see behind the mapper. Each window starts
    the mapper's LSTM from zero state."""
    with torch.no_grad():
        out = mapper(batch)
    return {**batch, "ik_joints": out["joints"], "ik_rotations": out["joint_rotations"]}


def _to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def validation_data(cfg: ExperimentConfig, data_cfg: DataConfig) -> tuple[DataConfig, list | None] | None:
    """The validation DataConfig (and clips for a directory source), or None for ``val.source: none``."""
    v = cfg.val
    if v.source == "none":
        return None
    bs = v.batch_size or data_cfg.batch_size
    noise = v.noise or data_cfg.noise
    if v.source == "generated":
        return replace(data_cfg, source="generated", seed=v.seed, batch_size=bs, noise=noise, offsets="random",
                       offset_subject_base=data_cfg.offset_subject_base + 1_000_000, num_workers=0), None
    clips = [c for c in load_motion_clips(v.source) if c.subject in v.subjects]
    if not clips:
        raise InputError(f"val.subjects {list(v.subjects)}: no sequences of these subjects in {v.source}")
    offsets = data_cfg.offsets
    if offsets != "random" and Path(offsets).resolve() == Path(v.source).resolve():
        others = tuple(sorted({c.subject for c in load_motion_clips(v.source)} - set(v.subjects)))
        exclude = others
    else:
        offsets, exclude = "random", ()
    return replace(data_cfg, source=v.source, seed=v.seed, batch_size=bs, noise=noise, offsets=offsets,
                   exclude_subjects=exclude, offset_subject_base=data_cfg.offset_subject_base + 1_000_000,
                   num_workers=0), clips


def training_data(cfg: ExperimentConfig, world_size: int) -> tuple[DataConfig, list | None, int]:
    """Per-rank training DataConfig, clips (file sources) and the global batch size."""
    d = cfg.data
    if cfg.train.global_batch:
        if cfg.train.global_batch % world_size:
            raise InputError(f"train.global_batch={cfg.train.global_batch} is not divisible by the world size "
                             f"{world_size}")
        d = replace(d, batch_size=cfg.train.global_batch // world_size)
    if cfg.val.source not in ("generated", "none") and d.source != "generated" and \
            Path(d.source).resolve() == Path(cfg.val.source).resolve():
        d = replace(d, exclude_subjects=tuple(sorted(set(d.exclude_subjects) | set(cfg.val.subjects))))
    d = replace(d, seed=data_seed(cfg.train.seed, d.seed))
    clips = None if d.source == "generated" else load_motion_clips(d.source, d.exclude_subjects)
    return d, clips, d.batch_size * world_size


def total_steps(cfg: ExperimentConfig, clips: list | None, global_batch: int) -> tuple[int, int]:
    """(total steps, steps per epoch)."""
    t = cfg.train
    spe = t.steps_per_epoch
    if not spe:
        if clips is None:
            spe = GENERATED_STEPS_PER_EPOCH
        else:
            spe = max(1, sum(c.num_frames for c in clips) // (cfg.data.window * global_batch))
    steps = t.steps if t.steps else int(math.ceil(t.epochs * spe))
    if steps < 1:
        raise InputError("train.steps (or train.epochs) gives no training step")
    return steps, spe


class CsvLog:
    """``log.csv`` with the fixed :data:`LOG_COLUMNS` (empty cells for what a row does not have)."""

    def __init__(self, path: Path, resume_step: int | None = None):
        self.path = path
        rows = []
        if resume_step is not None and path.is_file():
            with path.open(newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if r.get("step") and int(r["step"]) <= resume_step]
        self.fh = path.open("w", newline="")
        self.writer = csv.DictWriter(self.fh, fieldnames=LOG_COLUMNS, extrasaction="ignore")
        self.writer.writeheader()
        for r in rows:
            self.writer.writerow(r)
        self.fh.flush()

    def write(self, row: dict[str, Any]) -> None:
        self.writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


def _tensorboard(out_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed: skip silently
        return None
    try:
        return SummaryWriter(log_dir=str(out_dir / "tensorboard"))
    except Exception:
        return None


def _interrupt_on_sigterm():
    """SIGTERM (a scheduler, ``kill``, a background job whose SIGINT is ignored) stops training like
    Ctrl-C: the last checkpoint is saved. Returns the previous handler (None off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def validate(estimator: Estimator, batches: list[dict[str, torch.Tensor]], loss_cfg: LossConfig,
             device: torch.device) -> dict[str, float]:
    """Mean loss components over ``batches`` and the pooled MPJPE (mm, 20 joints) in eval mode.

    The torch RNG state is restored afterwards so validation never changes the training stream.
    """
    was_training = estimator.training
    rng = torch.get_rng_state()
    estimator.eval()
    sums: dict[str, float] = {}
    err, frames = 0.0, 0
    for b in batches:
        b = _to_device(b, device)
        out = estimator(b)
        with torch.no_grad():
            losses = estimator_loss(estimator, out, b, loss_cfg)
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            e, n = mpjpe_sums(out["joints"], b["joints"], out["inputs"]["frame_valid"])
        err, frames = err + e, frames + n
    res = {("loss" if k == "total" else k): v / len(batches) for k, v in sums.items()}
    res["mpjpe_mm"] = 1000.0 * err / max(frames, 1)
    torch.set_rng_state(rng)
    estimator.train(was_training)
    return res


# ------------------------------------------------------------------------------------------------
# the loop


def resolve_resume(path: str | Path) -> Path:
    """A run directory (its ``checkpoints/last``) or a checkpoint directory with a train state."""
    p = Path(path)
    if (p / "checkpoints" / "last").is_dir():
        return p / "checkpoints" / "last"
    return resolve_checkpoint(p)


def resume_config(path: str | Path) -> dict[str, Any]:
    """The experiment config stored in a resumable checkpoint (raw dict)."""
    d, meta = read_checkpoint_config(resolve_resume(path))
    if not isinstance(meta.get("config"), dict):
        raise InputError(f"{d}/config.json has no experiment config; pass --config as well")
    return meta["config"]


def train(cfg: ExperimentConfig, out_dir: str | Path, resume: str | Path | None = None,
          log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train ``cfg``; write logs and checkpoints under ``out_dir`` (rank 0 only).

    Args:
        cfg: the experiment config.
        out_dir: run directory (created).
        resume: a run directory or a ``checkpoints/last`` directory to continue from.
        log: where one-line messages go (default: stderr, rank 0 only).
    Returns:
        a summary dict (``steps``, ``last_train``, ``last_val``, ``best``, ``out_dir``, ``checkpoint``).
    """
    ctx = setup_distributed(cfg.train.device)
    try:
        return _train(cfg, Path(out_dir), resume, log, ctx)
    finally:
        cleanup(ctx)


def _train(cfg: ExperimentConfig, out_dir: Path, resume, log, ctx: DistContext) -> dict[str, Any]:
    t = cfg.train
    say = (log or (lambda m: print(m, file=sys.stderr))) if ctx.is_main else (lambda m: None)
    if t.threads > 0:
        torch.set_num_threads(t.threads)
    device = ctx.device
    data_cfg, clips, global_batch = training_data(cfg, ctx.world_size)
    steps, steps_per_epoch = total_steps(cfg, clips, global_batch)
    seed_everything(t.seed)
    estimator = build_estimator(cfg.model, device=device)
    if t.init_from and resume is None:
        init = t.init_from
        if Path(init, "checkpoints", "best").is_dir():  # a run directory: its best checkpoint
            init = str(Path(init, "checkpoints", "best"))
        loaded, info = load_checkpoint(init, device=device)
        check_architecture(Path(info.get("path", init)) / "model.safetensors", loaded.state_dict(),
                           estimator.state_dict(), f"train.init_from: the model config, kind {cfg.model.kind}, "
                           f"{cfg.model.sensors} sensors")
        estimator.load_state_dict(loaded.state_dict())
        del loaded
        say(f"empose train: weights initialised from {init}")
    mapper = ik_mapper(cfg, device)
    estimator.train()
    optimizer = torch.optim.Adam(estimator.net.parameters(), lr=t.lr, betas=tuple(t.adam_betas),
                                 weight_decay=t.weight_decay)
    step, best, accum, n_accum = 0, {"metric": t.best_metric, "value": None, "step": None}, {}, 0
    nw = max(1, data_cfg.num_workers)
    worker_states: list | None = None
    # streams[j]: data-stream state after the last consumed batch of the worker that made batch j (mod nw)
    # of the whole run; a loader started at step k gets it in worker (j - k) % nw (round-robin order)
    streams: list = [None] * nw
    rank_rng = None
    resume_dir = None
    if resume is not None:
        resume_dir = resolve_resume(resume)
        loaded, _ = load_checkpoint(resume_dir, device=device)
        check_architecture(resume_dir / "model.safetensors", loaded.state_dict(), estimator.state_dict(),
                            f"the run's model config, kind {cfg.model.kind}, {cfg.model.sensors} sensors")
        estimator.load_state_dict(loaded.state_dict())
        del loaded
        st = load_train_state(resume_dir)
        try:
            optimizer.load_state_dict(st["optimizer"])
        except (ValueError, KeyError, RuntimeError) as exc:
            raise ModelFileError(f"{resume_dir / 'train_state.json'}: optimizer state does not fit the model "
                                 f"({exc})") from None
        # load_state_dict restores the saved param_groups, lr included: the config's train.lr (e.g.
        # --resume RUN --set train.lr=1e-4) must win, or a lowered rate would be silently ignored.
        saved_lr = float(optimizer.param_groups[0]["lr"])
        for group in optimizer.param_groups:
            group["lr"] = t.lr
        if saved_lr != t.lr:
            say(f"empose train: learning rate {saved_lr:g} -> {t.lr:g} (train.lr)")
        step, best = int(st["step"]), st.get("best", best)
        accum = {k: v.to(device) for k, v in st.get("accum", {}).items()}
        n_accum = int(st.get("n_accum", 0))
        ranks = st["ranks"]
        if len(ranks) != ctx.world_size or st.get("num_workers") != data_cfg.num_workers:
            say(f"empose train: warning: resuming with world size {ctx.world_size} / {data_cfg.num_workers} data "
                f"workers instead of {len(ranks)} / {st.get('num_workers')}: data streams restart (not bit-exact)")
        else:
            rank_rng = ranks[ctx.rank]["rng"]
            streams = list(ranks[ctx.rank]["streams"])
            worker_states = [streams[(i + step) % nw] for i in range(nw)]
        say(f"empose train: resumed from {resume_dir} at step {step}")
    parallel = wrap_model(estimator.net, ctx, t.sync_batchnorm)
    estimator.set_parallel(parallel)

    val_batches: list = []
    vd = validation_data(cfg, data_cfg) if ctx.is_main else None
    if vd is not None:
        vcfg, vclips = vd
        synth = WindowSynthesizer(vcfg, seed=vcfg.seed, clips=vclips)
        val_batches = [synth.batch() for _ in range(cfg.val.batches)]
        if mapper is not None:
            val_batches = [with_mapper_inputs(mapper, _to_device(b, device)) for b in val_batches]

    csv_log = tb = None
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        import yaml

        (out_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        csv_log = CsvLog(out_dir / "log.csv", resume_step=step if resume is not None else None)
        tb = _tensorboard(out_dir)
    say(f"empose train: {cfg.model.kind} {cfg.model.sensors} sensors, {estimator.num_parameters:,} parameters, "
        f"{steps} steps, global batch {global_batch} x {data_cfg.window} frames, world size {ctx.world_size}, "
        f"device {device}, out {out_dir}")

    loader = make_loader(data_cfg, rank=ctx.rank, with_state=True, worker_states=worker_states, clips=clips)
    start_step = step

    frames_per_step = global_batch * data_cfg.window
    last_train: dict[str, float] = {}
    last_val: dict[str, float] = {}

    def checkpoint_state() -> dict[str, Any]:
        per_rank = gather_objects({"rng": rng_states(device), "streams": list(streams)}, ctx)
        return {"step": step, "epoch": step / steps_per_epoch, "world_size": ctx.world_size,
                "num_workers": data_cfg.num_workers, "optimizer": optimizer.state_dict(), "best": best,
                "accum": dict(accum), "n_accum": n_accum, "ranks": per_rank}

    def save_last() -> Path:
        state = checkpoint_state()  # collective: every rank calls
        path = out_dir / "checkpoints" / "last"
        if ctx.is_main:
            save_checkpoint(path, estimator, data=cfg.data, config=to_dict(cfg), train_state=state,
                            training={"step": step, "epoch": step / steps_per_epoch, "train": last_train,
                                      "val": last_val, "best": best})
        return path

    bar = None
    if ctx.is_main and t.progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, initial=step, unit="step", dynamic_ncols=True, file=sys.stderr, leave=True)
    t0 = time.perf_counter()
    t_log, step_log = t0, step
    it = iter(loader)  # draws a base seed from the global torch RNG: restore the RNG states after it
    if rank_rng is not None:
        set_rng_states(rank_rng, device)
    elif ctx.enabled:  # same init on every rank (seeded above); different dropout masks per rank
        torch.manual_seed(t.seed + 7919 * ctx.rank)
    old_term = _interrupt_on_sigterm()
    try:
        while step < steps:
            batch = next(it)
            s = batch.pop("stream")
            batch = _to_device(batch, device)
            if mapper is not None:
                batch = with_mapper_inputs(mapper, batch)
            optimizer.zero_grad(set_to_none=True)
            out = estimator(batch)
            losses = estimator_loss(estimator, out, batch, cfg.loss)
            losses["total"].backward()
            if t.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(estimator.net.parameters(), t.grad_clip)
            optimizer.step()
            step += 1
            streams[(s["worker"] + start_step) % nw] = s["state"]
            for k, v in losses.items():
                v = v.detach()
                accum[k] = accum[k] + v if k in accum else v.clone()
            n_accum += 1
            if step % t.log_every == 0 or step == steps:
                now = time.perf_counter()
                rate = (step - step_log) / max(now - t_log, 1e-9)
                t_log, step_log = now, step
                vals = all_reduce_mean({k: float(v) / n_accum for k, v in accum.items()}, ctx)
                accum, n_accum = {}, 0
                last_train = {("loss" if k == "total" else k): v for k, v in vals.items()}
                if ctx.is_main:
                    row = {"step": step, "epoch": step / steps_per_epoch, "split": "train", **last_train,
                           "lr": optimizer.param_groups[0]["lr"], "steps_per_s": rate,
                           "frames_per_s": rate * frames_per_step, "elapsed_s": now - t0}
                    csv_log.write(row)
                    if tb is not None:
                        for k, v in last_train.items():
                            tb.add_scalar(f"train/{k}", v, step)
                        tb.add_scalar("train/steps_per_s", rate, step)
                    if bar is not None:
                        bar.set_postfix(loss=f"{last_train['loss']:.4f}", refresh=False)
            if bar is not None:
                bar.update(1)
            if val_batches and (step % t.val_every == 0 or step == steps):
                last_val = validate(estimator, val_batches, cfg.loss, device)
                row = {"step": step, "epoch": step / steps_per_epoch, "split": "val", **last_val,
                       "elapsed_s": time.perf_counter() - t0}
                csv_log.write(row)
                if tb is not None:
                    for k, v in last_val.items():
                        tb.add_scalar(f"val/{k}", v, step)
                value = last_val[t.best_metric]
                if best["value"] is None or value < best["value"]:
                    best = {"metric": t.best_metric, "value": value, "step": step}
                    save_checkpoint(out_dir / "checkpoints" / "best", estimator, data=cfg.data, config=to_dict(cfg),
                                    dtype=t.save_dtype, training={"step": step, "val": last_val, "best": best})
            if step % t.checkpoint_every == 0 or step == steps:
                save_last()
    except KeyboardInterrupt:
        if not ctx.enabled:
            say(f"empose train: interrupted at step {step}; saving {out_dir / 'checkpoints' / 'last'}")
            save_last()
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if bar is not None:
            bar.close()
        if csv_log is not None:
            csv_log.close()
        if tb is not None:
            tb.close()
        del it, loader
    ckpt = out_dir / "checkpoints" / "last"
    say(f"empose train: done at step {step}; last train loss {last_train.get('loss', float('nan')):.4f}"
        + (f", val loss {last_val['loss']:.4f}, val MPJPE {last_val['mpjpe_mm']:.1f} mm" if last_val else "")
        + f"; checkpoints in {ckpt.parent}")
    return {"steps": step, "last_train": last_train, "last_val": last_val, "best": best, "out_dir": str(out_dir),
            "checkpoint": str(ckpt), "world_size": ctx.world_size, "rank": ctx.rank,
            "weights_sha256": weights_digest(estimator)}


__all__ = ["CONFIG_DIR", "ExperimentConfig", "TrainConfig", "ValConfig", "config_names", "experiment_from_dict",
           "load_config_dict", "load_experiment_config", "resume_config", "seed_everything", "train", "validate"]
