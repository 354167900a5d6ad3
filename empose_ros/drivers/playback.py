"""EM-POSE file playback as a paced :class:`TrackerDriver`.

Plays one ``*_clean.npz`` sequence (:func:`empose_core.data.empose_format.read_sequence`) or every
sequence of a folder in file-name order (:class:`~empose_core.data.empose_format.EmposeDataset`, the
root folder only), at the file's rate or resampled to ``rate`` (positions linear, orientations
slerp). The released files store no frame rate: they are taken to be at ``file_fps`` or, if that is
0, :data:`~empose_core.data.empose_format.REAL_DATA_FPS_ESTIMATE` (30 Hz); files written by empose
store theirs.

Frames: the files' world frame (the simulator's files: SMPL axes, y up); positions metres, rotation
matrices converted to quaternions (x, y, z, w). The 12 columns are reduced to ``sensors``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from empose_core.errors import DataFileError, InputError
from empose_ros.drivers.base import DriverFrame, DriverInfo, EndOfStream, TrackerDriver, resample_stream


class PlaybackDriver(TrackerDriver):
    """Replays EM-POSE sequence files (module docstring).

    Args:
        path: a ``*_clean.npz`` file or a folder of them.
        sensors: sensors to publish ('12', '6' or names).
        rate: output rate in Hz (0 = the file's rate).
        file_fps: the files' rate in Hz (0 = stored in the file, else 30).
        loop: start over after the last file.

    Raises:
        DataFileError: the path does not exist, holds no sequence, or a file is unreadable.
    """

    def __init__(self, path: str, sensors: str = "12", rate: float = 0.0, file_fps: float = 0.0,
                 loop: bool = True) -> None:
        from empose_core.sensors import get_sensor_set

        self.path = Path(path).expanduser()
        self.sensor_set = get_sensor_set(sensors, what="sensors")
        self.rate = float(rate)
        self.file_fps = float(file_fps)
        self.loop = bool(loop)
        self._files: list[Path] = []
        self._frames: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._file = -1
        self._t = 0
        self._out_rate = self.rate  # 0 until the first file fixes it
        self.current_id: str | None = None

    def open(self) -> DriverInfo:
        from empose_core.data.empose_format import CLEAN_SUFFIX, EmposeDataset

        if self.path.is_dir():
            self._files = list(EmposeDataset(self.path).paths)
        elif self.path.is_file():
            if not self.path.name.endswith(".npz"):
                raise DataFileError(f"{self.path}: not an EM-POSE sequence file (*{CLEAN_SUFFIX})")
            self._files = [self.path]
        else:
            raise DataFileError(f"{self.path}: no such EM-POSE sequence file or folder")
        fps = self._load(0)
        rate = self._out_rate = self._out_rate or fps  # every file is resampled to the first one's rate
        names = ", ".join(p.name for p in self._files[:3]) + (" ..." if len(self._files) > 3 else "")
        return DriverInfo(self.sensor_set.names, rate, paced=True,
                          description=f"playback of {len(self._files)} file(s) ({names}) at {rate:g} Hz")

    def _load(self, i: int) -> float:
        from empose_core.data.empose_format import REAL_DATA_FPS_ESTIMATE, read_sequence
        from empose_core.rotations import matrix_to_quaternion

        seq = read_sequence(self._files[i])
        fps = seq.fps or self.file_fps or REAL_DATA_FPS_ESTIMATE
        idx = torch.tensor(self.sensor_set.indices, dtype=torch.long)
        pos = seq.sensor_pos.double().index_select(1, idx)
        rot = seq.sensor_oris.double().index_select(1, idx)
        valid = seq.sensor_masks.index_select(1, idx)
        # rows of invalid readings are zero in the files: give them a valid rotation before conversion
        eye = torch.eye(3, dtype=torch.float64).expand_as(rot)
        rot = torch.where(valid[..., None, None], rot, eye)
        q = matrix_to_quaternion(rot)
        self._frames = resample_stream(pos, q, valid, fps, self._out_rate or fps)
        self._file = i
        self._t = 0
        self.current_id = seq.id
        return fps

    def read_frame(self) -> DriverFrame | None:
        if self._frames is None:
            raise InputError("PlaybackDriver.read_frame: call open() first")
        pos, q, ok = self._frames
        if self._t >= pos.shape[0]:
            nxt = self._file + 1
            if nxt >= len(self._files):
                if not self.loop:
                    raise EndOfStream(f"playback: all {len(self._files)} file(s) played")
                nxt = 0
            self._load(nxt)
            pos, q, ok = self._frames
        t = self._t
        self._t += 1
        return DriverFrame(positions=pos[t].copy(), quaternions=q[t].copy(), valid=ok[t].copy())
