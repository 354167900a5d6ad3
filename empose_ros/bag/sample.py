"""Synthetic rosbag2 bags with ground truth: what a recording of the sensor node plus a motion-capture
ground truth would hold, made from :func:`empose_core.data.simulate.simulate_subject` (``empose bag simulate``,
``tools/make_sample_bags.py``, the sample bags in ``bags/``).

One bag = one synthetic subject performing several actions, one *take* per action, separated by a pause
of ``gap_s`` seconds without frames (longer than the estimator's ``reset_gap_s``, so every take starts
fresh, as separate takes do). Topics (stamps on a fixed epoch, 2023-11-14, so bags are reproducible;
message log time = stamp):

==========================  =============================  ==================================================
topic                       type                           content
==========================  =============================  ==================================================
``/trackers``               empose_msgs/TrackerArray       every frame: the 12 sensors (S_ORDER names), poses in
                                                           ``em_source_smpl`` (SMPL axes, metres), validity
                                                           (invalid sensors carry NaN), device frame counter
``/ground_truth/body``      empose_msgs/BodyEstimate       every frame, same stamp and counter: the GT SMPL
                                                           parameters (betas, root orientation, 21 joint
                                                           rotations, translation) and posed joints;
                                                           ``estimator`` = ``ground_truth``
``/ground_truth/action``    std_msgs/String                the action name at the first frame of each take
==========================  =============================  ==================================================

``custom_data``: ``empose.subject`` (the subject id) and ``empose.source``. The subject's sensor offsets
(``<subject>_offsets.npz``, EM-POSE format) are written into the bag directory; ``bag-eval`` finds them
there and gives them to the estimator as its calibration. Deterministic: same arguments, same bytes.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from empose_core.errors import InputError
from empose_ros import qos as Q
from empose_ros.bag import rosbag2 as R
from empose_ros.bag.cdr import CdrBuilder

#: 2023-11-14T22:13:20Z, the stamp of the first frame of a synthetic bag (as ManualClock's default).
EPOCH_NS = 1_700_000_000 * 1_000_000_000
FRAME_ID = "em_source_smpl"
DEFAULT_ACTIONS = ("walking", "arms", "lunges", "jumping_jacks")


@dataclass
class SampleBag:
    """What :func:`simulate_bag` wrote (``seconds``: first to last stamp)."""

    path: Path
    subject: str
    actions: tuple[str, ...]
    frames: int
    seconds: float
    fps: float
    noise: str
    offsets: Path
    bytes: int


def _tracker_msg(stamp: int, counter: int, names: Sequence[str], pos: np.ndarray, quat: np.ndarray,
                 valid: np.ndarray) -> bytes:
    b = CdrBuilder().header(stamp, FRAME_ID).u64(counter).strings(names).u32(len(names))
    for i in range(len(names)):
        b.header(stamp, FRAME_ID).pose(pos[i], quat[i])
    return b.seq_u8(valid.astype(np.uint8)).seq_f32([]).bytes()


def _gt_msg(stamp: int, counter: int, model: str, betas: np.ndarray, root_q: np.ndarray, body_pose: np.ndarray,
            trans: np.ndarray, joint_names: Sequence[str], joints: np.ndarray) -> bytes:
    b = CdrBuilder().header(stamp, FRAME_ID).string(model).seq_f32(betas).f64s(root_q).seq_f32(body_pose)
    b.f64s(trans).strings(joint_names).u32(len(joints)).f64s(joints.reshape(-1)).boolean(True).string("")
    return b.f32(1.0).string("ground_truth").stamp(0).u64(counter).bytes()


def simulate_bag(out: str | os.PathLike, *, subject_index: int = 0, seed: int = 0,
                 actions: Sequence[str] = DEFAULT_ACTIONS, seconds_per_action: float = 10.0, noise: str = "default",
                 fps: float = 60.0, gap_s: float = 1.0, compression: str = "zstd", force: bool = False,
                 chunk_size: int = 1 << 20) -> SampleBag:
    """Write a synthetic bag (module docstring).

    Args:
        out: the bag directory to create.
        subject_index: synthetic subject ``9001 + index`` (shape and offsets as ``empose simulate``'s).
        seed: data-set seed (motion, noise; :mod:`empose_core.data.simulate`).
        actions: canonical action names, one take each.
        seconds_per_action: length of each take (>= 10 s for jumping jacks to contain a jump).
        noise: EM noise profile (``none``, ``paper``, ``default``, ``realistic_dropouts``, ``harsh``).
        fps: frame rate (Hz); 60 is the rate the shipped model was trained at.
        gap_s: pause between takes (s).
        compression: MCAP chunk compression (``none``, ``lz4``, ``zstd``).
        force: replace an existing ``out``.

    Raises:
        InputError: bad arguments (unknown action or noise profile, ...), ``out`` exists.
    """
    from empose_core.bodymodel import default_body_model
    from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES
    from empose_core.data.empose_format import read_sequence
    from empose_core.data.simulate import simulate_subject
    from empose_core.rotations import axis_angle_to_quaternion, matrix_to_quaternion
    from empose_core.sensors.sets import SENSOR_NAMES

    from empose_ros.bag.writer import BagWriter

    if not actions:
        raise InputError("simulate_bag: give at least one action")
    if not (isinstance(fps, (int, float)) and 1.0 <= fps <= 1000.0):
        raise InputError(f"--fps {fps!r}: expected a rate in [1, 1000] Hz")
    if not gap_s > 0.5:
        raise InputError(f"--gap {gap_s!r}: expected more than 0.5 s (the estimator's reset gap)")
    out = Path(out)
    if out.exists() and not force:
        raise InputError(f"{out}: already exists (choose another name, or --force to replace it)")
    bm = default_body_model(10)
    model_name = str(getattr(bm.data, "name", "") or bm.model_type)
    joint_names = tuple(SMPL_BODY_JOINT_NAMES[:22])
    with tempfile.TemporaryDirectory(prefix="empose_bag_sim_") as tmp:
        seqs, off_path = simulate_subject(tmp, subject_index, seed=seed, actions=list(actions),
                                          minutes_per_action=seconds_per_action / 60.0, noise=noise, fps=fps,
                                          body_model=bm)
        subject = seqs[0].subject
        custom = {R.CUSTOM_SUBJECT: subject,
                  R.CUSTOM_SOURCE: f"empose bag simulate: subject {subject}, seed {seed}, noise {noise}, "
                                   f"{fps:g} Hz, actions {','.join(actions)}"}
        writer = BagWriter(out, compression=compression, chunk_size=chunk_size, chunk_interval_s=None,
                           custom_data=custom, overwrite=force)
        try:
            tq = R.EMPOSE_TOPICS["/trackers"].qos
            writer.add_topic("/trackers", R.TRACKER_ARRAY, [tq])
            writer.add_topic(R.GROUND_TRUTH_TOPIC, R.BODY_ESTIMATE, [Q.DEFAULT])
            writer.add_topic(R.ACTION_TOPIC, R.STRING, [Q.DEFAULT])
            step = int(round(1e9 / fps))
            t = EPOCH_NS
            counter = 0
            for info in seqs:
                seq = read_sequence(info.path)
                n = seq.num_frames
                quat = matrix_to_quaternion(seq.sensor_oris.double()).numpy()
                pos = seq.sensor_pos.double().numpy()
                valid = seq.sensor_masks.numpy().astype(bool)
                pos = np.where(valid[..., None], pos, np.nan)
                quat = np.where(valid[..., None], quat, np.nan)
                poses = seq.smpl_poses.reshape(n, 22, 3).double()
                betas = seq.smpl_shape.float().numpy()
                with torch.no_grad():
                    joints = bm.forward_joints(poses.to(bm.dtype), seq.smpl_shape[None].to(bm.dtype),
                                               seq.smpl_trans.to(bm.dtype)).joints[:, :22].double().numpy()
                root_q = axis_angle_to_quaternion(poses[:, 0]).numpy()
                body = seq.smpl_poses[:, 3:66].float().numpy()
                trans = seq.smpl_trans.double().numpy()
                writer.write(R.ACTION_TOPIC, CdrBuilder().string(info.action).bytes(), t)
                for k in range(n):
                    stamp = t + k * step
                    writer.write("/trackers", _tracker_msg(stamp, counter, SENSOR_NAMES, pos[k], quat[k], valid[k]),
                                 stamp)
                    writer.write(R.GROUND_TRUTH_TOPIC, _gt_msg(stamp, counter, model_name, betas, root_q[k], body[k],
                                                               trans[k], joint_names, joints[k]), stamp)
                    counter += 1
                last = t + (n - 1) * step
                t += n * step + int(round(gap_s * 1e9))
            total = counter
        finally:
            writer.close()
        offsets = out / off_path.name
        shutil.copyfile(off_path, offsets)
    size = sum(f.stat().st_size for f in out.iterdir())
    return SampleBag(out, subject, tuple(actions), total, (last - EPOCH_NS) / 1e9, float(fps), noise, offsets, size)


#: The sample bags of ``bags/`` (``tools/make_sample_bags.py`` writes them with these arguments).
SAMPLE_BAGS: dict[str, dict[str, Any]] = {
    "demo_9001": dict(subject_index=0, seed=0, actions=("walking", "arms", "lunges", "jumping_jacks"),
                      seconds_per_action=10.0, noise="default"),
    "dropouts_9002": dict(subject_index=1, seed=0, actions=("arms_fast", "head_and_shoulders", "lower_body"),
                          seconds_per_action=10.0, noise="realistic_dropouts"),
    "sitting_9003": dict(subject_index=2, seed=0, actions=("sitting", "calibration"), seconds_per_action=10.0,
                         noise="paper"),
}
#: The bag ``empose demo`` plays.
DEMO_BAG = "demo_9001"


def sample_bags_dir() -> Path:
    """``bags/`` of the source tree (the sample bags)."""
    return Path(__file__).resolve().parents[2] / "bags"
