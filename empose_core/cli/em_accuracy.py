"""``empose em-accuracy``: disagreement of EM sensors with an optical reference (supplement Sec. 5).

Library: :mod:`empose_core.evaluate.em_accuracy`; file formats and definitions in
``docs/em-accuracy.md``.
"""
from __future__ import annotations

import argparse
import json
from typing import Any

from empose_core.errors import InputError

_EPILOG = """examples:
  empose em-accuracy --em em.npz --optical optitrack.npz
  empose em-accuracy --em em.csv --optical optitrack.csv --json > accuracy.json
  empose em-accuracy --em em.npz --optical opt.npz --plot accuracy.png --position-frame sensor

files: .npz with positions (T,S,3) m, quaternions (T,S,4) (x,y,z,w) or rotations (T,S,3,3), optional
names (S,) and valid (T,S); or .csv with the columns frame,sensor,x,y,z,qx,qy,qz,qw (optional valid).
position: ||p_em - p_opt - mean(p_em - p_opt)|| in mm; angle: quaternion distance between R_em R and
R_opt in degrees, R the Procrustes-optimal constant rotation (SVD of sum R_em^T R_opt, det fix).
exit codes: 0 ok, 2 user error (one line on stderr)."""


def register(subparsers: Any) -> None:
    """Add the ``em-accuracy`` subcommand to the ``empose`` parser."""
    p = subparsers.add_parser(
        "em-accuracy", help="EM vs optical tracking disagreement per sensor (position mm, angle deg)",
        description="Compare two time-aligned 6-DoF pose streams per sensor (EM and an optical reference, one "
        "world frame) after removing the constant offset and rotation (supplement Sec. 5).",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--em", required=True, metavar="FILE", help="EM stream (.npz or .csv)")
    p.add_argument("--optical", required=True, metavar="FILE", help="optical reference stream (.npz or .csv)")
    p.add_argument("--position-frame", choices=("world", "sensor"), default="world",
                   help="frame of the constant position offset: world (supplement, default) or the optical "
                   "body's frame (a lever arm that turns with the sensor)")
    p.add_argument("--min-frames", type=int, default=2, metavar="N",
                   help="fewest frames valid in both streams per sensor (default 2)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw per-sensor box plots to this PNG")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from empose_core.evaluate.em_accuracy import em_accuracy, plot_em_accuracy, read_pose_stream

    if args.plot is not None and not str(args.plot).lower().endswith(".png"):
        raise InputError(f"--plot {args.plot}: must be a .png file")
    if args.min_frames < 2:
        raise InputError(f"--min-frames {args.min_frames}: must be at least 2")
    em = read_pose_stream(args.em)
    opt = read_pose_stream(args.optical)
    result = em_accuracy(em, opt, position_frame=args.position_frame, min_frames=args.min_frames)
    plot = plot_em_accuracy(result, args.plot) if args.plot is not None else None
    if args.json:
        d = result.to_dict()
        d["plot"] = None if plot is None else str(plot)
        print(json.dumps(d, indent=2))
    else:
        print(result.format_table())
        if plot is not None:
            print(f"plot: {plot}")
    return 0
