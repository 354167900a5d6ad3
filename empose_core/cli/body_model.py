"""``empose body-model info``: what a body-model file holds (vertices, joints, betas, type, height, sha256)."""
from __future__ import annotations

import argparse
import json
from typing import Any

EPILOG = """\
examples:
  empose body-model info                                  # the embedded default body model
  empose body-model info --model ~/smplh/neutral/model.npz
  empose body-model info --model basicmodel_neutral_lbs_10_207_0_v1.1.0.pkl --json

Files: AMASS SMPL-H model.npz, SMPL/SMPL-H .pkl (read by a restricted unpickler that refuses
anything but arrays: no chumpy needed), SMPL-X-style .npz. 'height_m' is the y extent of the
mean shape in the zero pose (T-pose), in metres.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("body-model", help="inspect body-model files",
                              description="Inspect SMPL-family body-model files and the embedded default.",
                              epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(title="commands", metavar="COMMAND")
    info = sub.add_parser("info", help="vertices, joints, betas, model type, height, sha256 of a model file",
                          description="Load a body-model file, validate it and report what it holds.",
                          epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    info.add_argument("--model", default="default", metavar="PATH|default",
                      help="body-model file (.npz or .pkl) or 'default' for the embedded model (default: default)")
    info.add_argument("--json", action="store_true", help="print the report as JSON")
    info.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def model_info(model: str) -> dict[str, Any]:
    """The report of ``empose body-model info`` for ``model`` (a path or 'default') as a dict."""
    from empose_core.bodymodel import load_body_model_data

    data = load_body_model_data(model)
    y = data.v_template[:, 1]  # zero pose + mean shape = the template itself
    return {
        "name": data.name, "model_type": data.model_type, "vertices": data.num_vertices,
        "faces": int(data.faces.shape[0]), "joints": data.num_joints, "betas": data.num_betas,
        "expression_dirs": 0 if data.expression_dirs is None else int(data.expression_dirs.shape[2]),
        "posedirs": "nonzero" if data.has_posedirs else "zero",
        "height_m": round(float(y.max() - y.min()), 4), "sha256": data.sha256, "path": data.source,
    }


def run_info(args: argparse.Namespace) -> int:
    info = model_info(args.model)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        width = max(len(k) for k in info)
        for key, value in info.items():
            print(f"{key + ':':<{width + 1}} {value}")
    return 0
