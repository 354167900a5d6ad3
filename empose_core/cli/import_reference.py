"""``empose import-reference MODEL_DIR [--out DIR]``: a released EM-POSE model as an empose checkpoint.

What is converted and how: :mod:`empose_core.models.reference_import` and ``docs/import-reference.md``.
"""
from __future__ import annotations

import argparse
import json
from typing import Any

_EPILOG = """examples:
  empose import-reference ~/em-pose/experiments/1615631737-IEF-2x512-N2-... --out models/paper_lgd_rnn_6
  empose import-reference 1615631737-IEF-... --body-model ~/smplh/neutral/model.npz --force
  empose model info --checkpoint models/paper_lgd_rnn_6

The folder must hold the reference's config.json (training flags) and model.pth (weights). model.pth is
read with weights_only=True: a pickle that would run code is refused. The embedded SMPL-H body model is
dropped; the default output folder is MODEL_DIR-empose next to MODEL_DIR."""


def register(subparsers: Any) -> None:
    """Add the ``import-reference`` subcommand to the ``empose`` parser."""
    p = subparsers.add_parser(
        "import-reference", help="convert a released EM-POSE model (model.pth + config.json) into an empose checkpoint",
        description="Convert a released EM-POSE model folder (the reference's config.json and model.pth) into an "
        "empose checkpoint (safetensors + JSON, paper normalisation, no body model inside).",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model_dir", metavar="MODEL_DIR", help="the released model folder (<id>-<summary>/)")
    p.add_argument("--out", metavar="DIR", default=None, help="checkpoint folder to write (default MODEL_DIR-empose)")
    p.add_argument("--body-model", metavar="FILE", default="default",
                   help="body model the converted LGD renders with: 'default' (embedded) or an SMPL-H model file; "
                   "the reference was trained with the neutral SMPL-H (default 'default')")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--json", action="store_true", help="print the import report as JSON")
    p.add_argument("--verbose", action="store_true", help="also list every key mapping")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from empose_core.models.reference_import import import_reference

    path, report = import_reference(args.model_dir, args.out, body_model=args.body_model, overwrite=args.force)
    if args.json:
        d = report.to_dict()
        d["checkpoint"] = str(path)
        print(json.dumps(d, indent=2, default=str))
        return 0
    for line in report.lines():
        print(line)
    if args.verbose:
        for src, dst, shape in report.mapping:
            print(f"  {src} -> {dst} {tuple(shape)}")
    print(f"wrote {path} (load with: empose model info --checkpoint {path})")
    return 0
