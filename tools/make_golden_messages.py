#!/usr/bin/env python3
"""Write the golden CDR fixtures ``test/golden/tracker_array.bin`` and ``test/golden/body_estimate.bin``.

Each file holds the CDR bytes (little-endian, header ``00 01 00 00``) of one fixed small message built by
:func:`sample_tracker_frame` / :func:`sample_body_estimate` and serialized with rosbags' Jazzy typestore
(:func:`empose_ros.msgs.convert.serialize`). ``test/test_ros_messages.py`` compares today's serialization
(rosbags and cyclonedds) with these bytes, so any change of the wire format (a field added, renamed in a
way that changes order, retyped, or a different encoder) fails the test. After an intended change of a
``.msg`` file, rerun this script, commit the new ``.bin`` files and update the pinned type hashes.

Usage: ``python tools/make_golden_messages.py [--check] [--out DIR]`` (``--check``: compare, write nothing,
exit 1 on a difference).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from empose_ros.msgs.convert import BodyEstimateMsgData, TrackerFrame, serialize, to_msg  # noqa: E402

GOLDEN_DIR = REPO / "test" / "golden"


def sample_tracker_frame() -> TrackerFrame:
    """Three sensors, the last invalid, per-sensor stamps that differ, quality known."""
    return TrackerFrame(
        stamp_ns=1_700_000_000_123_456_789, frame_id="em_source", frame=4242,
        names=("back", "left_lower_arm", "right_lower_arm"),
        positions=[[0.125, -0.5, 1.0], [0.25, 0.75, -1.5], [0.0, 0.0, 0.0]],
        quaternions=[[0.0, 0.0, 0.0, 1.0], [0.5, -0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]],
        valid=np.array([True, True, False]),
        sensor_stamps_ns=np.array([1_700_000_000_123_456_789, 1_700_000_000_124_000_000,
                                   1_700_000_000_125_000_001], dtype=np.int64),
        quality=np.array([1.0, 0.5, np.nan], dtype=np.float32))


def sample_body_estimate() -> BodyEstimateMsgData:
    """A valid estimate with 10 betas, all 21 body joints and three joint positions."""
    return BodyEstimateMsgData(
        stamp_ns=1_700_000_000_123_456_789, frame_id="empose_smpl_world", frame=4242, valid=True,
        model="smplh", betas=np.arange(10, dtype=np.float32) / 8 - 0.5,
        root_orientation=[0.0, 0.6, 0.0, 0.8],
        body_pose=(np.arange(63, dtype=np.float32) - 31) / 64,
        root_translation=[0.125, 0.875, -0.25],
        joint_names=("pelvis", "head", "left_wrist"),
        joint_positions=[[0.125, 0.875, -0.25], [0.125, 1.5, -0.25], [0.75, 1.25, -0.25]],
        confidence=0.875, estimator="lgd_rnn", latency_ns=2_500_000)


def golden_messages() -> dict[str, tuple[str, bytes]]:
    """``{file name: (ROS type, CDR bytes)}`` of the fixtures, serialized now."""
    out = {}
    for name, data in (("tracker_array.bin", sample_tracker_frame()),
                       ("body_estimate.bin", sample_body_estimate())):
        msg = to_msg(data)
        out[name] = (msg.__msgtype__, serialize(msg))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--check", action="store_true", help="compare with the files, write nothing")
    parser.add_argument("--out", type=Path, default=GOLDEN_DIR, help="output directory")
    args = parser.parse_args(argv)
    status = 0
    for name, (typename, data) in golden_messages().items():
        path = args.out / name
        if args.check:
            same = path.is_file() and path.read_bytes() == data
            print(f"{path}: {'ok' if same else 'DIFFERS'} ({typename}, {len(data)} bytes)")
            status |= 0 if same else 1
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
            print(f"wrote {path} ({typename}, {len(data)} bytes)")
    return status


if __name__ == "__main__":
    sys.exit(main())
