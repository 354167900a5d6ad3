"""``empose calibrate``: a subject's sensor offsets from a calibration sequence (supplement Sec. 1).

Library: :mod:`empose_core.evaluate.calibration`; the method, decisions and output in
``docs/calibration.md``. The file written is read by training and the live system alike with
``SubjectOffsets.from_npz``.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

from empose_core.errors import DataFileError, InputError

_EPILOG = """examples:
  empose calibrate --sequence data/0402_calibration_M_clean.npz --out data/0402_offsets.npz
  empose calibrate --sequence 9001_calibration_M_clean.npz --out /tmp/9001_offsets.npz \\
      --frames 30:-30 --reject-outliers 3.5 --plot /tmp/9001_calibration.png
  empose calibrate --sequence rec.npz --out 0715_offsets.npz --body-model ~/smplh/neutral/model.npz --json

per sensor s and valid frame t: R(t) = R~(t)^T R_meas(t), t(t) = R~(t)^T (p_meas(t) - p~(t)) with the
site frame (R~, p~) of the ground-truth body; t = mean t(t), r = SVD rotation average of R(t)
(det fix), covs = covariance of t(t). Output: means (12,3) m, covs (12,3,3) m^2, r (12,3,3), vertex_ids (12,).
exit codes: 0 ok, 2 user error (one line on stderr)."""

OFFSETS_SUFFIX = "_offsets.npz"


def register(subparsers: Any) -> None:
    """Add the ``calibrate`` subcommand to the ``empose`` parser."""
    from empose_core.evaluate.calibration import DEFAULT_MAX_OFFSET, DEFAULT_MIN_FRAMES

    p = subparsers.add_parser(
        "calibrate", help="compute a subject's sensor offsets from a calibration sequence",
        description="Compute each sensor's offset from its site on the ground-truth body (supplement Sec. 1) "
        "and write <subject>_offsets.npz in the EM-POSE format.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequence", required=True, metavar="FILE",
                   help="EM-POSE-format sequence (*_clean.npz) with ground-truth SMPL and sensor readings")
    p.add_argument("--out", required=True, metavar="SUBJECT_offsets.npz",
                   help="output offsets file; its name must be <subject>_offsets.npz")
    p.add_argument("--body-model", default="default", metavar="default|PATH",
                   help="body model the ground truth was fitted with (default: the embedded model)")
    p.add_argument("--subject", default=None, metavar="ID",
                   help="expected subject id (checked against the sequence; default: the sequence's)")
    p.add_argument("--frames", default=None, metavar="A:B",
                   help="frame range to use, Python slice syntax (e.g. 0:600, 100:, :-30; default all)")
    p.add_argument("--reject-outliers", type=float, default=None, metavar="K",
                   help="reject frames whose position or rotation residual exceeds median + K*1.4826*MAD "
                   "(per sensor; 3.5 is usual; default: no rejection)")
    p.add_argument("--min-frames", type=int, default=DEFAULT_MIN_FRAMES, metavar="N",
                   help=f"fewest valid frames per sensor (default {DEFAULT_MIN_FRAMES})")
    p.add_argument("--max-offset", type=float, default=DEFAULT_MAX_OFFSET, metavar="M",
                   help=f"largest plausible median sensor-to-site distance in metres; more means the body "
                   f"model does not match the sequence (default {DEFAULT_MAX_OFFSET:g}; 0 = no check)")
    p.add_argument("--nan-readings", choices=("error", "mask"), default="error",
                   help="NaN/inf readings marked valid: refuse the file (default) or treat them as missing")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw the per-sensor residuals to this PNG")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")
    p.add_argument("--force", action="store_true",
                   help="calibrate even if --subject or the --out name's subject differs from the sequence's")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=run)


def check_out_path(out: str | Path, subject: str, force: bool = False, overwrite: bool = False) -> Path:
    """Validate the output path of an offsets file for ``subject``.

    The name must be ``<subject>_offsets.npz`` (what the dataset listing and
    ``SubjectOffsets.from_npz`` derive the subject from); another subject in the name is refused
    unless ``force``, an existing file unless ``overwrite``. Raises InputError naming the path.
    """
    p = Path(out)
    if not p.name.endswith(OFFSETS_SUFFIX) or p.name == OFFSETS_SUFFIX:
        raise InputError(f"--out {p}: the file name must be <subject>{OFFSETS_SUFFIX} (here {subject}{OFFSETS_SUFFIX}); "
                         f"the subject is read from the name")
    name_subject = p.name[:-len(OFFSETS_SUFFIX)]
    if name_subject != subject and not force:
        raise InputError(f"--out {p}: the file name is for subject '{name_subject}' but the calibration is of "
                         f"subject '{subject}'; name it {subject}{OFFSETS_SUFFIX} or pass --force")
    if p.exists() and not overwrite:
        raise InputError(f"--out {p}: exists; pass --overwrite to replace it")
    if p.exists() and not p.is_file():
        raise InputError(f"--out {p}: is not a file")
    return p


def run(args: argparse.Namespace) -> int:
    from empose_core.bodymodel import BodyModel, default_body_model, load_body_model_file
    from empose_core.data.empose_format import read_sequence, write_offsets
    from empose_core.evaluate.calibration import calibrate_sequence, parse_frame_range, plot_calibration
    import torch

    if args.plot is not None and not str(args.plot).lower().endswith(".png"):
        raise InputError(f"--plot {args.plot}: must be a .png file")
    if args.min_frames < 2:
        raise InputError(f"--min-frames {args.min_frames}: must be at least 2")
    if args.max_offset < 0:
        raise InputError(f"--max-offset {args.max_offset}: must be >= 0 metres")
    if args.reject_outliers is not None and not args.reject_outliers > 0:
        raise InputError(f"--reject-outliers {args.reject_outliers}: must be a positive number")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            seq = read_sequence(args.sequence, nan_readings=args.nan_readings)
        for w in caught:
            print(f"empose: warning: {w.message}", file=sys.stderr)
    except DataFileError as e:
        if "marked valid" in str(e) and args.nan_readings == "error":
            raise DataFileError(f"{e}; pass --nan-readings mask to treat them as missing") from None
        raise
    subject = args.subject if args.subject is not None else seq.subject
    if args.subject is not None and args.subject != seq.subject and not args.force:
        raise InputError(f"--subject {args.subject}: {seq.path} is a sequence of subject '{seq.subject}'; "
                         f"pass --force to calibrate it as '{args.subject}' anyway")
    out = check_out_path(args.out, subject, force=args.force, overwrite=args.overwrite)
    frames = parse_frame_range(args.frames, seq.num_frames)
    if args.body_model == "default":
        bm = default_body_model(10, dtype=torch.float64)
    else:
        data = load_body_model_file(args.body_model)
        try:
            bm = BodyModel(data, num_betas=10, dtype=torch.float64)
        except InputError as e:  # e.g. fewer than the sequence's 10 betas
            raise InputError(f"--body-model {args.body_model}: {e} (the sequence stores 10 betas)") from None
    result = calibrate_sequence(seq, bm, frames=frames, subject=subject, force=args.force,
                                min_frames=args.min_frames, outlier_mad=args.reject_outliers,
                                max_offset=args.max_offset if args.max_offset > 0 else None)
    write_offsets(out, result.offsets)
    plot = plot_calibration(result, args.plot) if args.plot is not None else None
    if args.json:
        d = result.to_dict()
        d["out"] = str(out)
        d["plot"] = None if plot is None else str(plot)
        print(json.dumps(d, indent=2))
    else:
        print(result.format_table())
        print(f"wrote {out}")
        if plot is not None:
            print(f"plot: {plot}")
    return 0
