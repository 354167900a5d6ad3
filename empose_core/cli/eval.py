"""``empose eval``: evaluate models on EM-POSE-format sequences (paper and deploy protocols).

The protocols, splits and outputs are described in ``docs/evaluation.md``; the running itself is
:mod:`empose_core.evaluate.protocol`, the plots :mod:`empose_core.evaluate.plots`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path
from typing import Any

EPILOG = """\
protocols:
  paper    the reference (evaluate_real.py): whole sequences normalised once with the GT root
           translation and the first frame's GT root orientation, 256-frame chunks with the LSTM state
           carried over, the first frame's shape for the whole sequence; default split 'avail'
           (frames with any of the 12 sensors missing excluded)
  deploy   the live configuration: causal back-sensor normalisation, no ground truth at the input,
           per-frame shape, root compared in the deploy frame; default split 'all'

examples:
  empose eval --data $EM_DATA_REAL --model lgd_rnn_6                      # paper protocol, subjects 1-4
  empose eval --data $EM_DATA_REAL --model lgd_rnn_6 --cross-subject      # the hold-out subject
  empose eval --data test_set --model runs/lgd6 --protocol deploy --json
  empose eval --data test_set --model runs/a --model runs/b --model runs/c --plots plots/   # Table 2/7 style
  empose eval --data test_set --model runs/lgd12 --split miss --csv miss.csv
  empose eval --data test_set --model lbfgs_12 --protocol deploy --frame-stride 20   # optimisation baseline
  empose eval --data test_set_dropouts --protocol deploy --model lgd_rnn_12 --model lgd_rnn_12+two_stage_12

denoised models: PRIMARY+DENOISER[@W] runs the LGD model PRIMARY with its missing sensors filled in
from the denoiser's estimate (a two-stage model), at weight W (default 0.5) in its fit; the live
form is the estimator node's fallback_model (docs/two-stage.md).

optimisation baselines (no checkpoint; per-frame LBFGS with the shipped pose prior, built with the
normalisation of --protocol):
  lbfgs_6    6 sensors      lbfgs_12   12 sensors
  About 0.15 s of CPU per frame: use --frame-stride N (the baseline then computes only every N-th
  frame, each warm-started from the previous computed one; learned models still run on every frame
  and only their metrics use every N-th frame) and/or --max-frames N. No jitter with a stride.

Exit code 2 with a one-line message for bad input (no sequences, mixed sensor sets, unknown model,
offsets of another subject, data lacking the model's sensors)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.protocol import DEFAULT_CHUNK, OPTIMISATION_MODELS, PROTOCOLS

    p = subparsers.add_parser(
        "eval", help="evaluate models on EM-POSE-format sequences (MPJPE, PA-MPJPE, MPJAE, jitter)",
        description="Run one or more models over every sequence of an EM-POSE-format folder (the real data "
                    "or 'empose simulate' output) and report the EM-POSE metrics per sequence, pooled over all "
                    "frames, and per frame split (all / avail / miss, supplement Table 10).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, metavar="DIR", help="EM-POSE-format folder (*_clean.npz files)")
    p.add_argument("--model", dest="models", action="append", required=True, metavar="NAME|CKPT",
                   help="a shipped model name, a checkpoint directory, an 'empose train' run directory, an "
                        f"optimisation baseline ({', '.join(OPTIMISATION_MODELS)}) or PRIMARY+DENOISER[@W] (below); "
                        "repeat to compare several models in one table")
    p.add_argument("--protocol", choices=PROTOCOLS, default="paper", help="evaluation protocol (default paper)")
    p.add_argument("--cross-subject", action="store_true", help="evaluate DIR/hold_out/ instead of DIR")
    p.add_argument("--split", choices=SPLITS, default=None,
                   help="frame split of the tables (default: 'avail' for paper, 'all' for deploy)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (no table, no bar)")
    p.add_argument("--csv", metavar="FILE", help="also write the per-sequence numbers as CSV")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots (per action, over time, per joint) here")
    p.add_argument("--plot-sequence", metavar="ID", help="sequence of the over-time plot (default: the first)")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, metavar="N",
                   help=f"chunk length in frames for chunked models (default {DEFAULT_CHUNK}, the reference)")
    p.add_argument("--frame-stride", type=int, default=1, metavar="N",
                   help="evaluate every N-th frame of each sequence (default 1); the optimisation baseline "
                        "computes only those frames, learned models run on all and subsample the metrics")
    p.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="evaluate only the first N frames of each sequence (default: whole sequences)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--offsets", metavar="FILE",
                   help="a <subject>_offsets.npz given to the model instead of each sequence's own offsets")
    p.add_argument("--force", action="store_true", help="accept --offsets of another subject")
    p.add_argument("--pelvis-aware", action="store_true",
                   help="paper protocol with the pelvis-aware sensor normalisation (not the reference)")
    p.add_argument("--fps", type=float, default=None, metavar="HZ",
                   help="frame rate for jitter (default: the file's fps, else 30 Hz as the real data)")
    p.add_argument("--threads", type=int, default=1, metavar="N",
                   help="torch CPU threads (default 1: fastest for these many small ops on a shared CPU)")
    p.add_argument("--no-batch", action="store_true",
                   help="run sequences one at a time (same numbers, slower; for checking)")
    p.add_argument("--per-sequence", action="store_true",
                   help="with several models, also print every model's per-sequence table")
    p.set_defaults(func=run)


def _model_line(r: Any) -> str:
    m = r.model
    if m["kind"] == "optimisation":
        line = (f"model {r.label}: optimisation baseline (per-frame LBFGS), {m['sensors']} sensors, "
                f"{m['normalisation']} normalisation, no weights ({r.checkpoint or 'built in'})")
    else:
        line = (f"model {r.label}: {m['kind']}, {m['sensors']} sensors, trained with {m['normalisation']} "
                f"normalisation, {m['parameters']:,} parameters ({r.checkpoint})")
    return line + f"; ran on {r.computed_frames:,} frames"


def _splits_table(rows: dict[str, Any]) -> str:
    from empose_core.evaluate.tables import comparison_table

    text = comparison_table(rows, digits=1)
    first, rest = text.split("\n", 1)
    return first.replace("| model", "| split", 1) + "\n" + rest


def _csv(results: dict[str, Any], split: str | None) -> str:
    if len(results) == 1:
        return next(iter(results.values())).table(split).to_csv()
    lines: list[str] = []
    for k, (label, r) in enumerate(results.items()):
        body = r.table(split).to_csv().splitlines()
        if k == 0:
            lines.append("model," + body[0])
        label_cell = '"' + label.replace('"', '""') + '"' if any(c in label for c in ',"\n') else label
        lines += [f"{label_cell},{row}" for row in body[1:]]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from empose_core.errors import InputError
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.protocol import DEFAULT_SPLIT, evaluate

    if args.chunk < 1:
        raise InputError(f"--chunk must be a positive number of frames, got {args.chunk}")
    if args.frame_stride < 1:
        raise InputError(f"--frame-stride must be a positive number of frames, got {args.frame_stride}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be a positive number of frames, got {args.max_frames}")
    if args.fps is not None and not args.fps > 0:
        raise InputError(f"--fps must be positive, got {args.fps}")
    if args.pelvis_aware and args.protocol != "paper":
        raise InputError("--pelvis-aware applies to the paper protocol only")
    if args.csv is not None and Path(args.csv).is_dir():
        raise InputError(f"--csv {args.csv}: is a folder, expected a file name")
    split = args.split or DEFAULT_SPLIT[args.protocol]
    bar: Any = None

    def on_start(total: int) -> None:
        nonlocal bar
        if not args.json:
            from tqdm import tqdm

            bar = tqdm(total=total, desc="eval", unit="seq", file=sys.stderr, leave=False)

    def progress(seq: Any) -> None:
        if bar is not None:
            bar.set_postfix_str(seq.id, refresh=False)
            bar.update(1)

    t0 = time.perf_counter()
    seen: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            results = evaluate(args.data, args.models, protocol=args.protocol, cross_subject=args.cross_subject,
                               chunk=args.chunk, offsets=args.offsets, force=args.force,
                               pelvis_aware=args.pelvis_aware, device=args.device, batch=not args.no_batch,
                               fps=args.fps, progress=progress, on_start=on_start, num_threads=args.threads,
                               frame_stride=args.frame_stride, max_frames=args.max_frames)
        finally:
            if bar is not None:
                bar.close()
            for w in caught:
                msg = str(w.message).replace("\n", " ")
                if msg not in seen:
                    seen.append(msg)
                    print(f"empose: warning: {msg}", file=sys.stderr)
    elapsed = time.perf_counter() - t0

    plot_paths = []
    if args.plots is not None:
        from empose_core.evaluate.plots import write_evaluation_plots

        plot_paths = write_evaluation_plots(results, args.plots, split=split, sequence=args.plot_sequence)
    if args.csv is not None:
        out = Path(args.csv)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(_csv(results, split))

    if args.json:
        if len(results) == 1:
            obj = next(iter(results.values())).to_dict(split)
        else:
            obj = {label: r.to_dict(split) for label, r in results.items()}
        print(json.dumps(obj, indent=2, allow_nan=False))
        return 0

    first = next(iter(results.values()))
    n_seq = len(first.sequences)
    n_frames = sum(s.num_frames for s in first.sequences)
    print(f"empose eval: protocol {args.protocol}, data {first.data} ({n_seq} sequences, {n_frames} frames"
          + (f", the first {args.max_frames} of each" if args.max_frames is not None else "") + f"), split {split}"
          + (f", chunk {args.chunk}" if first.chunked else ""))
    if args.frame_stride > 1:
        n = args.frame_stride
        print(f"frame stride {n}: the metrics use frames 0, {n}, {2 * n}, ... of each sequence only (no jitter); "
              "the optimisation baseline computed only those frames, warm-started from the previous computed one")
    for r in results.values():
        print(_model_line(r))
    print()
    if len(results) == 1:
        r = first
        print(r.table(split).to_text(include_jitter=False))
        print("frame splits (supplement Table 10; all = avail + miss):")
        print(_splits_table({s: r.table(s) for s in SPLITS}))
    else:
        from empose_core.evaluate.tables import comparison_table

        if args.per_sequence:
            for r in results.values():
                print(r.table(split).to_text(include_jitter=False))
        print(f"comparison (split {split}; mean ± pooled std):")
        print(comparison_table({label: r.table(split) for label, r in results.items()}, digits=1))
        print("frame splits (supplement Table 10):")
        rows = {f"{label} [{s}]": r.table(s) for label, r in results.items() for s in SPLITS}
        print(comparison_table(rows, digits=1))
    if args.csv is not None:
        print(f"csv: {args.csv}")
    for p in plot_paths:
        print(f"plot: {p}")
    print(f"took {elapsed:.1f} s")
    return 0
