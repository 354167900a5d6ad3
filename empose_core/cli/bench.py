"""``empose bench [SUITE]``: timing suites (default ``models``), as a table or JSON.

``SUITES`` maps a suite name to a :class:`Suite`; a new suite adds one entry (its ``run`` gets
the parsed arguments and returns a JSON-ready dict, ``format`` turns that dict into text).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Suite:
    help: str
    run: Callable[[argparse.Namespace], dict[str, Any]]
    format: Callable[[dict[str, Any]], str]


def _run_lbs(args: argparse.Namespace) -> dict[str, Any]:
    from empose_core.bench.lbs import run_lbs_bench
    from empose_core.bodymodel import load_body_model_data

    return run_lbs_bench(load_body_model_data(args.model), repeat=args.repeat)


def _format_lbs(result: dict[str, Any]) -> str:
    from empose_core.bench.lbs import format_table

    return format_table(result)


def _run_data(args: argparse.Namespace) -> dict[str, Any]:
    from empose_core.bench.data import run_data_bench

    return run_data_bench(batches=max(5, 4 * args.repeat))


def _format_data(result: dict[str, Any]) -> str:
    from empose_core.bench.data import format_table

    return format_table(result)


def _run_train(args: argparse.Namespace) -> dict[str, Any]:
    from empose_core.bench.train import run_train_bench

    return run_train_bench(config=getattr(args, "config", None) or "lgd_rnn_12", steps=max(3, args.repeat),
                           device=getattr(args, "device", "auto"))


def _format_train(result: dict[str, Any]) -> str:
    from empose_core.bench.train import format_table

    return format_table(result)


def _run_models(args: argparse.Namespace) -> dict[str, Any]:
    from empose_core.bench.models import run_models_bench

    models = [m.strip() for m in args.models.split(",") if m.strip()] if args.models else None
    return run_models_bench(models, frames=args.frames, offline_frames=args.offline_frames,
                            reference_frames=args.reference_frames, reference=not args.no_reference,
                            compile=args.compile, int8=getattr(args, "int8", False),
                            fill_in=getattr(args, "fill_in", None))


def _format_models(result: dict[str, Any]) -> str:
    from empose_core.bench.models import format_table

    return format_table(result)


SUITES: dict[str, Suite] = {
    "models": Suite("estimator inference: streaming latency p50/p99 (1/2 threads), offline frames/s, peak RSS, "
                    "and the reference-style path (full mesh + autograd) for comparison (--models, --frames)",
                    _run_models, _format_models),
    "lbs": Suite("body-model skinning: full mesh, joints only, 12-vertex subset; B=1/256; 1/2 threads",
                 _run_lbs, _format_lbs),
    "data": Suite("training windows per second (virtual sensors + noise), in-process and 1/2 loader workers",
                  _run_data, _format_data),
    "train": Suite("training steps/s and frames/s with the data loader, loader alone, compute alone (--config)",
                   _run_train, _format_train),
}

EPILOG = """\
suites:
{suites}

examples:
  empose bench                          # the models suite: lgd_rnn_6 and lgd_rnn_12 inference
  empose bench models --models lgd_rnn_12 --frames 2000 --json
  empose bench lbs --model ~/smplh/neutral/model.npz --repeat 10
  empose bench lbs --json > lbs.json    # machine-readable rows (case, mode, batch, threads, median_ms)
  empose bench data                     # training-window throughput of the data pipeline
  empose bench train --config lgd_rnn_12 --json   # training throughput (steps/s, frames/s)

Timings depend on the machine and its load: run on an idle machine and compare medians.
"""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    suites = "\n".join(f"  {name:<8} {s.help}" for name, s in SUITES.items())
    p = subparsers.add_parser(
        "bench", help="time the hot paths (median ms over repeats, after warm-up)",
        description="Run a timing suite and print a table (or JSON). Nothing is asserted; numbers are "
                    "medians over --repeat calls after a warm-up call.",
        epilog=EPILOG.format(suites=suites), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite", nargs="?", default="models", choices=sorted(SUITES), metavar="SUITE",
                   help=f"which suite to run: {', '.join(sorted(SUITES))} (default: models)")
    p.add_argument("--model", default="default", metavar="PATH|default",
                   help="body-model file (.npz or .pkl) or 'default' for the embedded model (default: default)")
    p.add_argument("--repeat", type=_positive_int, default=5, metavar="N",
                   help="timed calls per number; the median is reported (default: 5)")
    p.add_argument("--config", default=None, metavar="NAME|FILE",
                   help="experiment config for the train suite (default: lgd_rnn_12)")
    p.add_argument("--device", default="auto", metavar="DEVICE",
                   help="device for the train suite: auto, cpu, cuda (default: auto)")
    p.add_argument("--models", default=None, metavar="A,B",
                   help="models suite: comma-separated shipped checkpoint names, checkpoint directories or "
                        "experiment configs (untrained: timing only) (default: lgd_rnn_6,lgd_rnn_12,two_stage_12, "
                        "each the shipped checkpoint of that name if there is one, plus any other shipped checkpoint)")
    p.add_argument("--frames", type=_positive_int, default=2000, metavar="N",
                   help="models suite: streamed frames per latency number, with the shape held (after "
                        "the 2 s shape warm-up of a reset stream, timed apart) (default: 2000)")
    p.add_argument("--offline-frames", type=_positive_int, default=10000, metavar="N",
                   help="models suite: length of the offline recording (default: 10000)")
    p.add_argument("--reference-frames", type=_positive_int, default=2560, metavar="N",
                   help="models suite: frames for the reference-style offline rate (default: 2560)")
    p.add_argument("--no-reference", action="store_true",
                   help="models suite: skip the reference-style path (slow)")
    p.add_argument("--compile", action="store_true",
                   help="models suite: also time StreamingEstimator(compile=True) (minutes of torch.compile per model)")
    p.add_argument("--int8", action="store_true",
                   help="models suite: also time weights='int8' (weight-only int8 LSTM/LGD matrices) and report "
                        "how far its joints are from float32")
    p.add_argument("--fill-in", metavar="DENOISER", default=None,
                   help="models suite: also time each LGD model's stream with this two-stage denoiser filling in "
                        "a missing sensor (e.g. two_stage_12; the estimator node's fallback_model)")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    suite = SUITES[args.suite]
    result = suite.run(args)
    print(json.dumps(result, indent=2) if args.json else suite.format(result))
    return 0
