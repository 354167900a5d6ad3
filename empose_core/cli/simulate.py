"""``empose simulate``: write a synthetic EM-POSE-like data set (and optionally a preview picture).

The files have exactly the layout of the real EM-POSE data (``<subject>_<action>_M_clean.npz``,
``<subject>_offsets.npz``, ``hold_out/``), so every empose command reads them like the real data.
What is generated: :mod:`empose_core.data.simulate` and ``docs/simulate.md``.
"""
from __future__ import annotations

import argparse
import time
from typing import Any

from empose_core.errors import InputError

_EPILOG = """examples:
  empose simulate --out /tmp/synth --subjects 2 --seed 7 --preview /tmp/synth.png
  empose simulate --out /tmp/synth6 --sensors 6 --noise none --actions arms,walking --minutes-per-action 0.2
  empose simulate --out /tmp/synth_ho --subjects 5 --hold-out 1 --fps 30

default size: a real subject's share of the EM-POSE test set (supplement Table 9) x 0.4, at
least 10 s per action: 3.0 min per subject (0.34 min per action on average)."""


def _actions(value: str) -> list[str]:
    return [a.strip() for a in value.split(",") if a.strip()]


def register(subparsers: Any) -> None:
    """Add the ``simulate`` subcommand to the ``empose`` parser."""
    from empose_core.data.empose_format import CANONICAL_ACTIONS
    from empose_core.sensors.noise import noise_profile_names

    p = subparsers.add_parser(
        "simulate", help="write a synthetic EM-POSE-like data set (real file format)",
        description="Write synthetic subjects in exactly the EM-POSE file format: procedural motion "
        "on the default body model, virtual sensors with per-subject offsets, a noise profile.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must be empty or missing)")
    p.add_argument("--subjects", type=int, default=2, metavar="N", help="number of subjects (default 2)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--actions", type=_actions, default=None, metavar="A,B,...",
                   help=f"comma-separated actions (default all: {', '.join(CANONICAL_ACTIONS)})")
    p.add_argument("--minutes-per-action", type=float, default=None, metavar="X",
                   help="minutes of every action per subject (default: Table 9 proportions x 0.4, "
                   "at least 10 s)")
    p.add_argument("--sensors", choices=("12", "6"), default="12",
                   help="worn sensors; the files always hold 12 columns, with 6 the others are masked "
                   "(default 12)")
    p.add_argument("--noise", default="default", metavar="PROFILE",
                   help=f"noise profile: {', '.join(noise_profile_names())} (default 'default')")
    p.add_argument("--offset-draw", choices=("sequence", "mean", "frame"), default="sequence",
                   help="translational sensor offset: one draw per sequence (default), the subject mean, "
                   "or a draw per frame")
    p.add_argument("--hold-out", type=int, default=0, metavar="K",
                   help="the last K subjects go to DIR/hold_out/ (default 0)")
    p.add_argument("--preview", default=None, metavar="PNG",
                   help="also draw the first subject's sequences (one row per action) to this PNG")
    p.add_argument("--fps", type=float, default=60.0,
                   help="frame rate in Hz (default 60; the real clean files are ~30)")
    p.add_argument("--force", action="store_true",
                   help="allow a non-empty DIR (the data set files in it are replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from empose_core.bodymodel import default_body_model
    from empose_core.data.empose_format import read_sequence
    from empose_core.data.simulate import simulate_dataset

    if args.preview is not None and not str(args.preview).lower().endswith(".png"):
        raise InputError(f"--preview {args.preview}: must be a .png file")
    bar: Any = None
    progress: Any = False
    if not args.quiet:
        from tqdm import tqdm

        total = args.subjects * (len(args.actions) if args.actions else 9)

        def progress(info: Any) -> None:
            nonlocal bar
            if bar is None:  # created on the first file: argument errors print without a bar
                bar = tqdm(total=total, desc="simulate", unit="seq", leave=False, initial=0)
            bar.set_postfix_str(f"{info.subject} {info.action}", refresh=False)
            bar.update(1)
    t0 = time.perf_counter()
    try:
        report = simulate_dataset(args.out, subjects=args.subjects, seed=args.seed, actions=args.actions,
                                  minutes_per_action=args.minutes_per_action, sensor_set=args.sensors,
                                  noise=args.noise, hold_out=args.hold_out, fps=args.fps, progress=progress,
                                  offset_draw=args.offset_draw, force=args.force)
    finally:
        if bar is not None:
            bar.close()
    print(report.summary())
    print(f"  took {time.perf_counter() - t0:.1f} s")
    if args.preview is not None:
        from empose_core.visualize import preview_strip

        first = report.subjects[0]
        seqs = [read_sequence(s.path) for s in report.sequences if s.subject == first]
        path = preview_strip(seqs, default_body_model(10), args.preview, frames_per_action=6,
                             title=f"empose simulate: subject {first}, seed {args.seed}, "
                             f"sensors {args.sensors}, noise {args.noise}")
        print(f"preview: {path}")
    return 0
