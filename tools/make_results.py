#!/usr/bin/env python
"""Regenerate docs/results.md: evaluate checkpoints on the synthetic test set under both protocols.

    python tools/make_results.py                       # every shipped checkpoint
    python tools/make_results.py lgd_rnn_6 birnn_6 runs/lgd6_no_rnn --out /tmp/results.md

Steps:

1. if the data folder (default ``test_set``) is missing, write it with
   ``empose simulate --subjects 2 --seed 1234 --out test_set``;
2. every model named on the command line (shipped names, checkpoint or run directories; default:
   all shipped checkpoints) that cannot be loaded is skipped with a message;
3. the rest are evaluated with ``empose eval`` logic (:func:`empose_core.evaluate.protocol.evaluate`)
   under each protocol (default ``paper`` and ``deploy``);
4. the Markdown file gets, per protocol, the Table 2-style comparison, the Table 10-style frame
   splits, each model's per-sequence table (reference README layout) and the three plots (PNG
   files in ``--img-dir``, linked relative to the Markdown file), plus the commands that
   reproduce every number.

Exit code 0 when something was written, 1 when no model could be evaluated, 2 for bad arguments.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

DEFAULT_DATA = "test_set"
SIM_ARGS = ["--subjects", "2", "--seed", "1234"]


def _ensure_data(data: Path) -> None:
    if data.is_dir() and any(data.glob("*_clean.npz")):
        return
    cmd = [sys.executable, "-m", "empose_core.cli.main", "simulate", *SIM_ARGS, "--out", str(data), "--quiet"]
    print(f"make_results: {data} is missing; running: empose simulate {' '.join(SIM_ARGS)} --out {data}",
          file=sys.stderr)
    subprocess.run(cmd, check=True, cwd=str(REPO))


def _usable_models(names: list[str]) -> list[str]:
    from empose_core.errors import EmposeError
    from empose_core.evaluate.protocol import load_model

    ok = []
    for n in names:
        try:
            load_model(n)
        except EmposeError as exc:
            print(f"make_results: skipping model {n!r}: {exc}", file=sys.stderr)
            continue
        ok.append(n)
    return ok


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def _section(protocol: str, results: dict, out_md: Path, img_dir: Path, data: str, models: list[str]
             ) -> list[str]:
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.plots import write_evaluation_plots
    from empose_core.evaluate.protocol import DEFAULT_SPLIT
    from empose_core.evaluate.tables import comparison_table

    split = DEFAULT_SPLIT[protocol]
    cmd = (f"empose eval --data {data} --protocol {protocol} "
           + " ".join(f"--model {m}" for m in models) + f" --plots {_rel(img_dir / protocol, Path.cwd())}")
    lines = [f"## Protocol `{protocol}`", "", f"Command: `{cmd}`", ""]
    lines += [f"Default split `{split}`; mean ± pooled std over (frame, joint) entries; MPJPE/PA-MPJPE in mm, "
              "MPJAE in degrees, jitter in m/s³.", ""]
    lines += [comparison_table({k: r.table(split) for k, r in results.items()}, digits=1), ""]
    lines += ["Frame splits (supplement Table 10: `all` = `avail` + `miss`):", ""]
    lines += [comparison_table({f"{k} [{s}]": r.table(s) for k, r in results.items() for s in SPLITS}, digits=1), ""]
    for k, r in results.items():
        m = r.model
        lines += [f"### {k}: per sequence ({protocol}, split `{split}`)", "",
                  f"{m['kind']}, {m['sensors']} sensors, trained with `{m['normalisation']}` normalisation, "
                  f"{m['parameters']:,} parameters" + ("; " + "; ".join(r.warnings) if r.warnings else "") + ".",
                  "", "```", r.table(split).to_text(digits=4, include_jitter=False).rstrip(), "```", ""]
    paths = write_evaluation_plots(results, img_dir / protocol, split=split)
    lines += ["Plots:", ""]
    lines += [f"![{p.stem}]({_rel(p, out_md.parent)})" for p in paths]
    return lines + [""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help="shipped names or checkpoint/run directories (default: all shipped)")
    ap.add_argument("--data", default=DEFAULT_DATA, help=f"EM-POSE-format folder (default {DEFAULT_DATA}; "
                    "simulated when missing)")
    ap.add_argument("--out", default=str(REPO / "docs" / "results.md"), help="Markdown file to write")
    ap.add_argument("--img-dir", default=None, help="folder for the plots (default: <out dir>/img/results)")
    ap.add_argument("--protocols", default="paper,deploy", help="comma-separated protocols (default paper,deploy)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    args = ap.parse_args(argv)

    from empose_core.errors import EmposeError
    from empose_core.evaluate.protocol import PROTOCOLS, evaluate
    from empose_core.models.checkpoint import shipped_checkpoints

    protocols = [p.strip() for p in args.protocols.split(",") if p.strip()]
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad or not protocols:
        print(f"make_results: unknown protocol(s) {bad}; valid: {list(PROTOCOLS)}", file=sys.stderr)
        return 2
    names = args.models or shipped_checkpoints()
    if not names:
        print("make_results: no models given and no shipped checkpoints in empose_core/assets/models; "
              "nothing to evaluate", file=sys.stderr)
        return 1
    data = Path(args.data)
    out_md = Path(args.out)
    img_dir = Path(args.img_dir) if args.img_dir else out_md.parent / "img" / "results"
    _ensure_data(data)
    models = _usable_models(names)
    if not models:
        print("make_results: none of the models could be loaded; nothing written", file=sys.stderr)
        return 1

    lines = ["# Results on the synthetic test set", "",
             "Generated by `python tools/make_results.py " + " ".join(args.models) + "`; do not edit by hand.", "",
             f"Data: `{data.as_posix()}`, written by `empose simulate {' '.join(SIM_ARGS)} --out {data.as_posix()}` "
             "(synthetic motion and sensors in the EM-POSE file format, not the real EM-POSE recordings). "
             "Protocols, splits and metric definitions: [evaluation.md](evaluation.md), [metrics.md](metrics.md).",
             ""]
    skipped = [n for n in names if n not in models]
    if skipped:
        lines += [f"Skipped (could not be loaded): {', '.join(f'`{n}`' for n in skipped)}.", ""]
    for protocol in protocols:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # recorded in each result's .warnings and printed below
            try:
                results = evaluate(data, models, protocol=protocol, num_threads=args.threads)
            except EmposeError as exc:
                print(f"make_results: {protocol}: {exc}", file=sys.stderr)
                return 2
        for r in results.values():
            for w in r.warnings:
                print(f"make_results: warning: {w}", file=sys.stderr)
        lines += _section(protocol, results, out_md, img_dir, data.as_posix(), models)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(lines).rstrip() + "\n")
    print(f"make_results: wrote {out_md} and plots in {img_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
