"""``empose train``: train an estimator from a named config or a YAML file (see docs/training.md)."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

EPILOG = """\
configs (empose_core/configs):
  lgd_rnn_6 lgd_rnn_12 lgd_6 lgd_12 birnn_6 birnn_12 resnet_6 resnet_12
                 supplement Tab. 5/6 hyper-parameters, deploy normalisation, mask input, noise + dropouts
  paper_*        the reference setup (paper normalisation, no mask input, no noise, leaked recon term)
  *_smoke        tiny versions that run in seconds (tests, smoke runs)

examples:
  empose train --config lgd_rnn_6_smoke --out runs/smoke
  empose train --config lgd_rnn_6 --out runs/lgd6 --set train.lr=0.001 --set data.num_workers=2
  empose train --config my_experiment.yaml --data amass:/data/amass --steps 200000
  empose train --resume runs/lgd6 --steps 60000          # continue (bit-exact) up to step 60000
  torchrun --nproc_per_node 4 -m empose_core.cli.main train --config lgd_rnn_12 --set train.global_batch=48

Writes OUT/config.yaml, OUT/log.csv, OUT/tensorboard/ (if tensorboard is installed),
OUT/checkpoints/last (resumable) and OUT/checkpoints/best (lowest validation loss).
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train an estimator (LGD RNN, LGD, BiRNN, ResNet) on synthesised sensor windows",
        description="Train an estimator on windows of motion (generated, an EM-POSE-format directory, or "
                    "AMASS) with virtual sensors, offsets and EM noise. Runs under torchrun for multi-process "
                    "DistributedDataParallel training.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="NAME|FILE",
                   help="a shipped config name or a YAML file (required unless --resume)")
    p.add_argument("--out", metavar="DIR", help="run directory (default: runs/<config>-<time>; with --resume: "
                   "the resumed run's directory)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.lr=0.001 (repeatable)")
    p.add_argument("--resume", metavar="DIR", help="continue from a run directory or its checkpoints/last")
    p.add_argument("--steps", type=int, metavar="N", help="total training steps (overrides train.steps)")
    p.add_argument("--data", metavar="DIR|generated|amass:DIR",
                   help="training motion source (overrides data.source)")
    p.add_argument("--json", action="store_true", help="print the final summary as JSON on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from empose_core.config import merge, parse_overrides
    from empose_core.errors import InputError
    from empose_core.train.trainer import experiment_from_dict, load_config_dict, resume_config, resolve_resume, train

    overrides = parse_overrides(args.overrides)
    if args.steps is not None:
        if args.steps < 1:
            raise InputError(f"--steps must be positive, got {args.steps}")
        overrides = merge(overrides, {"train": {"steps": args.steps}})
    if args.data is not None:
        overrides = merge(overrides, {"data": {"source": args.data}})
    if args.resume is None and args.config is None:
        raise InputError("--config NAME|FILE is required (or --resume DIR)")
    if args.config is not None:
        raw = load_config_dict(args.config)
    else:
        raw = resume_config(args.resume)
    cfg = experiment_from_dict(merge(raw, overrides))
    out = args.out
    if out is None:
        if args.resume is not None:
            ckpt = resolve_resume(args.resume)
            out = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else Path(args.resume)
        else:
            name = Path(args.config).stem
            out = Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    summary = train(cfg, out, resume=args.resume)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    return 0
