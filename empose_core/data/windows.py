"""Training windows with on-the-fly virtual sensors, offset augmentation and EM noise.

Training runs the data path backwards from motion: motion clip (generated, an EM-POSE-format
directory such as ``empose simulate`` output, or AMASS) -> random window of W frames -> body model ->
virtual sensors with a subject's offsets (one translational draw per sequence, supplement 2.2) ->
EM noise -> the normalisation of the model (``paper`` or ``deploy``) -> batch.

A batch (dict of tensors, B windows of W frames, 12 sensors in network order):

=================  ======================  ==========================================================
key                shape                   meaning
=================  ======================  ==========================================================
positions          (B, W, 12, 3)           normalised sensor positions (m), zero where mask is False
rotations          (B, W, 12, 3, 3)        normalised sensor rotations (columns = sensor axes)
mask               (B, W, 12) bool         sensor validity after noise and normalisation
pose               (B, W, 66)              target axis-angle [root (normalised) | 21 body joints]
betas              (B, 10)                 target shape
joints             (B, W, 22, 3)           target joints: FK of ``pose`` with trans = 0 (m)
joint_rotations    (B, W, 22, 3, 3)        target global joint orientations of that FK (normalised frame)
ik_joints          (B, W, 22, 3)           only with ``ik_inputs``: ``joints`` + N(0, ik_noise_m^2) (IK training input)
ik_rotations       (B, W, 22, 3, 3)        only with ``ik_inputs``: ``joint_rotations`` x exp(N(0, ik_noise_rad^2))
pelvis             (B, W, 3)               target pelvis position in the normalised frame (m)
offset_t           (B, 12, 3)              the subject's mean translational offsets (what the model is told)
offset_r           (B, 12, 3, 3)           the subject's rotational offsets
frame_valid        (B, W) bool             frames with a normalisation reference (deploy) and motion
=================  ======================  ==========================================================

Seeding: every random draw comes from a numpy Generator and a torch Generator seeded from
(config seed, rank, worker id), so a run is reproducible for a given number of workers and ranks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from empose_core.errors import DataFileError, InputError
from empose_core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from empose_core.sensors.normalisation import deploy_normalise, deploy_normalise_targets
from empose_core.sensors.offsets import SubjectOffsets, random_subject_offsets, sample_translations
from empose_core.sensors.sets import SENSOR_SET_12

NORMALISATIONS = ("deploy", "paper")
OFFSET_DRAWS = ("sequence", "frame", "mean")


@dataclass
class DataConfig:
    """Where training motion comes from and how windows are synthesised (one source of defaults)."""

    source: str = "generated"          # 'generated', an EM-POSE-format directory, or 'amass:DIR'
    window: int = 32                   # frames per training window (32 for LGD, 128 for baselines)
    batch_size: int = 12
    normalisation: str = "deploy"      # 'deploy' (live, sensors only) or 'paper' (reference, GT root)
    noise: str = "default"             # a noise profile or spec (empose_core.sensors.noise)
    offsets: str = "random"            # 'random' (pool of synthetic subjects) or a directory of *_offsets.npz
    offset_subjects: int = 32          # size of the synthetic offsets pool
    offset_subject_base: int = 10_000  # seed of the first synthetic offsets subject (validation uses a disjoint range)
    offset_draw: str = "sequence"      # 'sequence' (one draw per window), 'frame', or 'mean' (no augmentation)
    actions: tuple[str, ...] = ()      # generated motion: action types (empty = all)
    clip_seconds: float = 20.0         # generated motion: length of one clip
    pool_clips: int = 12               # generated motion: clips held per worker
    refresh_every: int = 4             # generated motion: batches between replacing one clip
    fps: float = 60.0
    seed: int = 0
    num_workers: int = 1               # DataLoader worker processes (1 keeps a 2-core CPU busy)
    exclude_subjects: tuple[str, ...] = ()  # EM-POSE-format source: subjects never used (held out)
    # two-stage IK training: noisy copies of the GT joints/orientations as inputs (ik_joints, ik_rotations)
    ik_inputs: bool = False
    ik_noise_m: float = 0.02           # joint position noise (std per coordinate, m)
    ik_noise_rad: float = 0.1          # joint orientation noise (std of the axis-angle perturbation, rad)
    ik_mapper: str = ""                # a joint_mapper checkpoint: IK inputs = its outputs on the noisy sensors

    def __post_init__(self) -> None:
        if self.normalisation not in NORMALISATIONS:
            raise InputError(f"data.normalisation must be one of {list(NORMALISATIONS)}, got {self.normalisation!r}")
        if self.offset_draw not in OFFSET_DRAWS:
            raise InputError(f"data.offset_draw must be one of {list(OFFSET_DRAWS)}, got {self.offset_draw!r}")
        if self.window < 4:
            raise InputError(f"data.window must be at least 4 frames, got {self.window}")
        if self.batch_size < 1:
            raise InputError(f"data.batch_size must be positive, got {self.batch_size}")


@dataclass
class MotionClipData:
    """One motion sequence as training needs it (SMPL frame, metres, radians)."""

    poses: np.ndarray     # (T, 66) float32 axis-angle
    trans: np.ndarray     # (T, 3) float32
    betas: np.ndarray     # (10,) float32
    name: str = ""
    subject: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])


class FileMotionPool:
    """Motion clips held in memory, from files (EM-POSE format or AMASS)."""

    def __init__(self, clips: list[MotionClipData], window: int, origin: str):
        usable = [c for c in clips if c.num_frames >= window]
        if not usable:
            lengths = sorted({c.num_frames for c in clips})[:5]
            raise DataFileError(f"{origin}: no sequence is at least {window} frames long (the window); "
                                f"found {len(clips)} sequences with lengths {lengths}...")
        self.clips = usable
        self.skipped = len(clips) - len(usable)
        weights = np.array([c.num_frames - window + 1 for c in usable], dtype=np.float64)
        self._p = weights / weights.sum()  # windows uniform over all valid start frames

    def sample(self, rng: np.random.Generator, batch: int) -> MotionClipData:
        return self.clips[int(rng.choice(len(self.clips), p=self._p))]

    def tick(self) -> None:
        pass

    def state_dict(self) -> dict:
        return {}


class GeneratedMotionPool:
    """Procedural motion, regenerated gradually so an infinite stream never repeats for long."""

    def __init__(self, cfg: DataConfig, rng: np.random.Generator, body_model,
                 specs: list[tuple[str, int]] | None = None):
        from empose_core.data.motion import ACTIONS, MIN_DURATION_S, generate_motion

        self._generate = generate_motion
        self._min_seconds = float(MIN_DURATION_S)
        self.actions = tuple(cfg.actions) or tuple(ACTIONS)
        unknown = [a for a in self.actions if a not in ACTIONS]
        if unknown:
            raise InputError(f"unknown action(s) {unknown}; valid: {list(ACTIONS)}")
        self.cfg, self.rng, self.body_model = cfg, rng, body_model
        self.specs: list[tuple[str, int]] = []  # (action, seed) of every clip: the pool's state
        if specs is None:
            self.clips = [self._new_clip() for _ in range(max(1, cfg.pool_clips))]
        else:
            self.clips = [self._make_clip(a, s) for a, s in specs]
            self.specs = [(str(a), int(s)) for a, s in specs]
        self._batches = 0

    def _make_clip(self, action: str, seed: int) -> MotionClipData:
        seconds = max(self.cfg.clip_seconds, 2 * self.cfg.window / self.cfg.fps, self._min_seconds)
        clip = self._generate(action, duration_s=seconds,
                              fps=self.cfg.fps, seed=seed, body_model=self.body_model)
        return MotionClipData(np.asarray(clip.poses, np.float32).reshape(-1, 66),
                              np.asarray(clip.trans, np.float32), np.asarray(clip.betas, np.float32)[:10],
                              f"{action}_{seed}")

    def _new_clip(self, slot: int | None = None) -> MotionClipData:
        action = self.actions[int(self.rng.integers(len(self.actions)))]
        seed = int(self.rng.integers(2 ** 31 - 1))
        if slot is None:
            self.specs.append((action, seed))
        else:
            self.specs[slot] = (action, seed)
        return self._make_clip(action, seed)

    def state_dict(self) -> dict:
        """The pool's state (clip recipes and batch counter; clips are regenerated from it)."""
        return {"specs": [list(s) for s in self.specs], "batches": self._batches}

    def sample(self, rng: np.random.Generator, batch: int) -> MotionClipData:
        return self.clips[int(rng.integers(len(self.clips)))]

    def tick(self) -> None:
        self._batches += 1
        if self.cfg.refresh_every > 0 and self._batches % self.cfg.refresh_every == 0:
            slot = int(self.rng.integers(len(self.clips)))
            self.clips[slot] = self._new_clip(slot)


def load_motion_clips(source: str, exclude_subjects: tuple[str, ...] = ()) -> list[MotionClipData]:
    """Motion clips from an EM-POSE-format directory or ``amass:DIR`` (60 fps)."""
    if source.startswith("amass:"):
        from empose_core.data.amass import iter_amass

        root = source[len("amass:"):]
        clips = [MotionClipData(s.poses.numpy() if torch.is_tensor(s.poses) else np.asarray(s.poses, np.float32),
                                np.asarray(s.trans, np.float32), np.asarray(s.betas, np.float32)[:10], str(s.id))
                 for s in iter_amass(root, target_fps=60.0)]
        if not clips:
            raise DataFileError(f"{root}: no AMASS sequences found")
        return clips
    from empose_core.data.empose_format import EmposeDataset

    path = Path(source)
    if not path.is_dir():
        raise DataFileError(f"training data source {source!r} is neither 'generated', 'amass:DIR' nor a directory")
    ds = EmposeDataset(path, hold_out=False)
    clips = []
    for entry, seq in zip(ds.entries, ds):
        if seq.subject in exclude_subjects:
            continue
        clips.append(MotionClipData(np.asarray(seq.smpl_poses, np.float32), np.asarray(seq.smpl_trans, np.float32),
                                    np.asarray(seq.smpl_shape, np.float32), seq.id, seq.subject))
    if not clips:
        raise DataFileError(f"{path}: every sequence belongs to an excluded subject {list(exclude_subjects)}")
    return clips


def load_offsets_pool(cfg: DataConfig) -> list[SubjectOffsets]:
    """Subject offsets to draw from: synthetic subjects, or every ``*_offsets.npz`` in a directory."""
    if cfg.offsets == "random":
        base = cfg.offset_subject_base
        return [random_subject_offsets(base + i, f"aug{base + i}") for i in range(max(1, cfg.offset_subjects))]
    path = Path(cfg.offsets)
    files = sorted(path.glob("*_offsets.npz")) if path.is_dir() else []
    if not files:
        raise DataFileError(f"data.offsets: no *_offsets.npz files in {cfg.offsets!r} (or use 'random')")
    pool = [SubjectOffsets.from_npz(f) for f in files]
    return [o for o in pool if o.subject not in cfg.exclude_subjects] or pool


class WindowSynthesizer:
    """Builds training batches (see the module docstring) from a motion pool."""

    def __init__(self, cfg: DataConfig, body_model=None, seed: int | None = None, clips=None,
                 state: dict | None = None):
        from empose_core.bodymodel import default_body_model
        from empose_core.sensors.noise import make_noise
        from empose_core.sensors.virtual import VirtualSensors

        self.cfg = cfg
        seed = cfg.seed if seed is None else seed
        self.rng = np.random.default_rng(seed)
        self.gen = torch.Generator().manual_seed(seed)
        self.body_model = body_model if body_model is not None else default_body_model(num_betas=10)
        self.sensors = VirtualSensors(self.body_model, SENSOR_SET_12)
        self.noise = make_noise(cfg.noise)
        self.offsets = load_offsets_pool(cfg)
        if cfg.source == "generated":
            specs = None if state is None else state["pool"]["specs"]
            self.pool = GeneratedMotionPool(cfg, self.rng, self.body_model, specs=specs)
        else:
            self.pool = FileMotionPool(clips if clips is not None else load_motion_clips(cfg.source, cfg.exclude_subjects),
                                       cfg.window, cfg.source)
        if state is not None:
            self._restore(state)

    def state_dict(self) -> dict:
        """Everything the next batches depend on: numpy/torch generator states and the motion pool's
        recipes. ``WindowSynthesizer(cfg, ..., state=s)`` continues exactly where ``s`` was taken."""
        return {"rng": self.rng.bit_generator.state, "gen": self.gen.get_state(), "pool": self.pool.state_dict()}

    def _restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.gen.set_state(state["gen"])
        if isinstance(self.pool, GeneratedMotionPool):
            self.pool._batches = int(state["pool"].get("batches", 0))

    def _windows(self):
        cfg, w = self.cfg, self.cfg.window
        poses, trans, betas = [], [], []
        for _ in range(cfg.batch_size):
            clip = self.pool.sample(self.rng, cfg.batch_size)
            start = int(self.rng.integers(0, clip.num_frames - w + 1))
            poses.append(clip.poses[start:start + w])
            trans.append(clip.trans[start:start + w])
            betas.append(clip.betas[:10])
        f = lambda a: torch.from_numpy(np.stack(a)).float()  # noqa: E731
        return f(poses), f(trans), f(betas)

    def _draw_offsets(self, b: int, w: int):
        subj = [self.offsets[int(self.rng.integers(len(self.offsets)))] for _ in range(b)]
        t_mean = torch.stack([o.means.float() for o in subj])
        r = torch.stack([o.r.float() for o in subj])
        if self.cfg.offset_draw == "mean":
            t_draw = t_mean
        else:
            t_draw = torch.stack([sample_translations(o, self.gen, per=self.cfg.offset_draw, shape=(w,),
                                                      dtype=torch.float32) for o in subj])
            if self.cfg.offset_draw == "sequence":
                t_draw = t_draw[:, 0]
        return t_mean, r, t_draw

    @torch.no_grad()
    def batch(self) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        poses, trans, betas = self._windows()
        b, w = poses.shape[:2]
        t_mean, r_off, t_draw = self._draw_offsets(b, w)
        root = axis_angle_to_matrix(poses[..., :3])
        if cfg.normalisation == "paper":
            # Reference: normalise the SMPL root by the window's first frame, trans = 0, then render.
            root_n = root[:, :1].transpose(-1, -2) @ root
            pose_t = torch.cat([matrix_to_axis_angle(root_n), poses[..., 3:]], dim=-1)
            meas = self.sensors.measurements(pose_t.reshape(b, w, 22, 3), betas, None, offsets=(t_draw, r_off))
            meas = self.noise(meas, self.gen, cfg.fps)
            pos, rot, mask = meas.positions, meas.rotations, meas.mask
            frame_valid = torch.ones(b, w, dtype=torch.bool)
            pelvis_n = self.body_model.rest_joints(betas)[:, None, 0].expand(b, w, 3)
        else:
            meas = self.sensors.measurements(poses.reshape(b, w, 22, 3), betas, trans, offsets=(t_draw, r_off))
            meas = self.noise(meas, self.gen, cfg.fps)
            pos, rot, mask, frame = deploy_normalise(meas.positions, meas.rotations, meas.mask, 0)
            pelvis = self.body_model.rest_joints(betas)[:, None, 0] + trans  # root rotates about J0
            root_n, pelvis_n = deploy_normalise_targets(root, pelvis, frame)
            pose_t = torch.cat([matrix_to_axis_angle(root_n), poses[..., 3:]], dim=-1)
            frame_valid = frame.valid
        fk = self.body_model.forward_joints(pose_t.reshape(b * w, 22, 3),
                                            betas[:, None].expand(b, w, 10).reshape(b * w, 10))
        joints = fk.joints[:, :22].reshape(b, w, 22, 3).float()
        joint_rot = fk.joint_rotations[:, :22].reshape(b, w, 22, 3, 3).float()
        self.pool.tick()
        out = {
            "positions": pos.float(), "rotations": rot.float(), "mask": mask,
            "pose": pose_t.float(), "betas": betas, "joints": joints, "joint_rotations": joint_rot,
            "pelvis": pelvis_n.float(), "offset_t": t_mean, "offset_r": r_off, "frame_valid": frame_valid,
        }
        if cfg.ik_inputs:
            from empose_core.models.two_stage import perturb_joints

            out["ik_joints"], out["ik_rotations"] = perturb_joints(joints, joint_rot, cfg.ik_noise_m,
                                                                   cfg.ik_noise_rad, self.gen)
        return out


class TrainingWindows(torch.utils.data.IterableDataset):
    """Infinite stream of training batches; each DataLoader worker synthesises its own.

    Use with ``torch.utils.data.DataLoader(ds, batch_size=None, num_workers=cfg.num_workers)``
    (see :func:`make_loader`). ``rank`` separates the streams of distributed processes.

    Resuming: with ``with_state=True`` every batch carries an extra key ``"stream"`` =
    ``{"worker": id, "state": WindowSynthesizer.state_dict()}`` taken after the batch was made;
    ``worker_states[i]`` (or None) restarts worker ``i`` from such a state. The DataLoader visits
    the workers round-robin, so after ``k`` consumed batches a new loader continues exactly if its
    worker ``i`` gets the last state of old worker ``(i + k) % num_workers``.
    """

    def __init__(self, cfg: DataConfig, rank: int = 0, num_batches: int | None = None, clips=None,
                 with_state: bool = False, worker_states: list | None = None):
        super().__init__()
        self.cfg, self.rank, self.num_batches, self.clips = cfg, rank, num_batches, clips
        self.with_state, self.worker_states = with_state, worker_states
        if cfg.source != "generated" and clips is None:
            self.clips = load_motion_clips(cfg.source, cfg.exclude_subjects)  # fail early, in the main process

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        torch.set_num_threads(1)
        seed = int(np.random.SeedSequence([self.cfg.seed, self.rank, wid]).generate_state(1)[0])
        state = self.worker_states[wid] if self.worker_states and wid < len(self.worker_states) else None
        synth = WindowSynthesizer(self.cfg, seed=seed, clips=self.clips, state=state)
        n = None if self.num_batches is None else math.ceil(self.num_batches / nw)
        i = 0
        while n is None or i < n:
            b = synth.batch()
            if self.with_state:
                b["stream"] = {"worker": wid, "state": synth.state_dict()}
            yield b
            i += 1


def make_loader(cfg: DataConfig, rank: int = 0, num_batches: int | None = None, with_state: bool = False,
                worker_states: list | None = None, clips=None):
    """DataLoader over :class:`TrainingWindows` with ``cfg.num_workers`` workers (0 = in-process)."""
    ds = TrainingWindows(cfg, rank=rank, num_batches=num_batches, clips=clips, with_state=with_state,
                         worker_states=worker_states)
    kwargs = {}
    if cfg.num_workers > 0:
        kwargs = {"persistent_workers": True, "prefetch_factor": 4}
    return torch.utils.data.DataLoader(ds, batch_size=None, num_workers=cfg.num_workers, **kwargs)


def chunk_ranges(num_frames: int, chunk: int = 256) -> list[tuple[int, int]]:
    """``[start, stop)`` ranges covering a sequence in evaluation chunks of ``chunk`` frames."""
    if chunk < 1:
        raise InputError(f"chunk length must be positive, got {chunk}")
    return [(s, min(s + chunk, num_frames)) for s in range(0, num_frames, chunk)]
