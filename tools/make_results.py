#!/usr/bin/env python
"""Regenerate docs/results.md: evaluate models on the synthetic test set and check the issue #4 targets.

    python tools/make_results.py                       # shipped checkpoints + lbfgs_6 + lbfgs_12
    python tools/make_results.py "LGD RNN 12=lgd_rnn_12" "BiRNN 12=runs/birnn_12" lbfgs_12 \\
        --ablation "Ours 6=lgd_rnn_6" --ablation "pos only=runs/pos_only" \\
        --ablation "ori only=runs/ori_only" --ablation "no RNN=runs/lgd_6" \\
        --denoise "2-stage 12=runs/two_stage_12" --frame-stride lbfgs_12=20 --out /tmp/results.md

Models are ``MODEL`` or ``LABEL=MODEL`` (the label is what the tables show; MODEL is anything
``empose eval --model`` takes: a shipped name, a checkpoint or run directory, ``lbfgs_6``/``lbfgs_12``).
Three groups:

* positional models: the main comparison (paper Table 2 style), the frame splits (Table 10 style),
  per-sequence tables and plots, and the **Targets** table at the top, which checks the "Must
  show" numbers of issue #4 from these results (:mod:`empose_core.evaluate.targets`: models found
  by kind and sensor count, comparisons on common frames, PASS / FAIL / N/A);
* ``--ablation LABEL=MODEL`` (repeatable): a supplement-Table-7-style table (e.g. "Ours 6", "pos only",
  "ori only", "no RNN"; the paper's real-data numbers are shown next to rows with those labels);
* ``--denoise LABEL=MODEL`` (repeatable): a supplement-Table-10-style section, the main 12-sensor LGD
  RNN against each of these (e.g. a two-stage model) on the ``all`` / ``avail`` / ``miss`` frames.

Slow models: ``--frame-stride [LABEL=]N`` and ``--max-frames [LABEL=]N`` (repeatable; a bare N applies
to every model without its own value). Without a bare ``--frame-stride`` the optimisation baseline
gets :data:`DEFAULT_OPTIMISATION_STRIDE` and the learned models 1. The optimisation baseline then
computes only every N-th frame (warm-started from the previous computed one); learned models run
on every frame and only their metrics are subsampled (``empose eval --frame-stride``). Each table says
which models ran with a stride.

Steps: write the data folder if missing (``empose simulate --subjects 2 --seed 1234 --out test_set``);
skip (with a message) models that cannot be loaded; evaluate the rest under each protocol of
``--protocols`` (default ``deploy``, the setting of the shipped models; ``paper,deploy`` adds the
paper protocol); write the Markdown file with the commands that reproduce every number.

Exit code 0 when something was written, 1 when no model could be evaluated, 2 for bad arguments.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any, NamedTuple, Sequence

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

DEFAULT_DATA = "test_set"
SIM_ARGS = ["--subjects", "2", "--seed", "1234"]
#: Frame stride of the optimisation baseline unless ``--frame-stride`` says otherwise.
DEFAULT_OPTIMISATION_STRIDE = 20
#: Models evaluated by default besides the shipped checkpoints.
DEFAULT_BASELINES = ("lbfgs_6", "lbfgs_12")
GROUPS = ("main", "ablation", "denoise")
#: Supplement Table 7 (real EM-POSE data, paper protocol): MPJPE / PA-MPJPE / MPJAE.
PAPER_TABLE7 = {"Ours 6": "35.4±21.3 / 27.0±16.3 / 14.9±10.0", "pos only": "38.6±32.0 / 31.4±25.2 / 17.7±12.4",
                "ori only": "80.9±81.4 / 53.5±46.3 / 18.0±13.6", "no RNN": "44.4±33.3 / 32.8±23.9 / 16.2±11.3",
                "no t": "44.0±34.0 / 32.8±22.3 / 15.8±10.6"}


class UsageError(Exception):
    """A bad command line (exit code 2)."""


class ModelSpec(NamedTuple):
    """One model of the command line: table ``label``, ``model`` argument, ``group`` (:data:`GROUPS`).
    (A NamedTuple, not a dataclass: the script is also loaded by file path, outside ``sys.modules``.)"""

    label: str
    model: str
    group: str


def parse_spec(text: str, group: str) -> ModelSpec:
    """``MODEL`` or ``LABEL=MODEL`` (an existing path containing '=' is taken as a model)."""
    from empose_core.evaluate.protocol import model_label

    if "=" in text and not Path(text).exists():
        label, model = (x.strip() for x in text.split("=", 1))
        if not label or not model:
            raise UsageError(f"{text!r}: expected LABEL=MODEL with a non-empty label and model")
        return ModelSpec(label, model, group)
    return ModelSpec(model_label(text), text, group)


def parse_per_model(values: Sequence[str], labels: set[str], option: str) -> tuple[int | None, dict[str, int]]:
    """``[LABEL=]N`` values -> (the bare default or None, label -> N)."""
    default, per = None, {}
    for v in values:
        label, _, num = v.rpartition("=")
        try:
            n = int(num)
        except ValueError:
            raise UsageError(f"{option} {v!r}: expected N or LABEL=N with a positive integer N") from None
        if n < 1:
            raise UsageError(f"{option} {v!r}: N must be a positive integer")
        if not label:
            default = n
        elif label not in labels:
            raise UsageError(f"{option} {v!r}: no model labelled {label!r} (labels: {sorted(labels)})")
        else:
            per[label] = n
    return default, per


def _ensure_data(data: Path) -> None:
    if data.is_dir() and any(data.glob("*_clean.npz")):
        return
    cmd = [sys.executable, "-m", "empose_core.cli.main", "simulate", *SIM_ARGS, "--out", str(data), "--quiet"]
    print(f"make_results: {data} is missing; running: empose simulate {' '.join(SIM_ARGS)} --out {data}",
          file=sys.stderr)
    subprocess.run(cmd, check=True, cwd=str(REPO))


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def _pm(m: Any, digits: int = 1) -> str:
    import math

    return "nan" if not math.isfinite(m.mean) else f"{m.mean:.{digits}f} ± {m.std:.{digits}f}"


def _nth(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def _sampling(r: Any) -> str:
    """How a model's frames were sampled, in words ('' for every frame)."""
    parts = []
    if r.frame_stride > 1:
        what = "computed and evaluated" if r.model["kind"] == "optimisation" else "evaluated"
        parts.append(f"every {_nth(r.frame_stride)} frame {what}")
    if r.max_frames is not None:
        parts.append(f"first {r.max_frames} frames of each sequence")
    return ", ".join(parts)


def _eval_command(data: str, protocol: str, items: Sequence[tuple[str, Any]]) -> str:
    r = items[0][1]
    cmd = [f"empose eval --data {data} --protocol {protocol}"]
    cmd += [f"--model {shlex.quote(m)}" for m, _ in items]
    if r.frame_stride > 1:
        cmd.append(f"--frame-stride {r.frame_stride}")
    if r.max_frames is not None:
        cmd.append(f"--max-frames {r.max_frames}")
    return " ".join(cmd)


def _commands(data: str, protocol: str, evaluated: Sequence[tuple[ModelSpec, Any]]) -> list[str]:
    """One ``empose eval`` line per distinct (stride, max_frames), models in order."""
    groups: dict[tuple[int, int | None], list[tuple[str, Any]]] = {}
    seen: set[str] = set()
    for spec, r in evaluated:
        if spec.model in seen:
            continue
        seen.add(spec.model)
        groups.setdefault((r.frame_stride, r.max_frames), []).append((spec.model, r))
    return [_eval_command(data, protocol, items) for items in groups.values()]


def _models_table(evaluated: Sequence[tuple[ModelSpec, Any]]) -> list[str]:
    lines = ["| label | model | group | kind | sensors | trained with | parameters | frames evaluated (split all) "
             "| frames computed | sampling | eval time [s] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for spec, r in evaluated:
        m = r.model
        frames = r.table("all").overall.frames
        norm = f"`{m['normalisation']}`" + (" (built for the protocol)" if m["kind"] == "optimisation" else "")
        lines.append(f"| {spec.label} | `{spec.model}` | {spec.group} | {m['kind']} | {m['sensors']} | {norm} | "
                     f"{m['parameters']:,} | {frames:,} | {r.computed_frames:,} | {_sampling(r) or 'every frame'} | "
                     f"{r.seconds:.0f} |")
    return lines


def _sampling_notes(results: dict[str, Any]) -> list[str]:
    notes = [f"`{k}`: {_sampling(r)}" for k, r in results.items() if _sampling(r)]
    if not notes:
        return []
    jitter = (" Jitter needs consecutive frames and is not computed with a frame stride, so a table with a "
              "strided model has no jitter column." if any(r.frame_stride > 1 for r in results.values()) else "")
    return ["Subsampled: " + "; ".join(notes) + "." + jitter, ""]


def ablation_table(results: dict[str, Any], split: str) -> list[str]:
    """Supplement Table 7 layout: one row per variant, MPJPE / PA-MPJPE / MPJAE (mean ± std)."""
    lines = ["| variant | MPJPE [mm] | PA-MPJPE [mm] | MPJAE [deg] | frames | paper, real data (Table 7) |",
             "|---|---|---|---|---|---|"]
    for k, r in results.items():
        o = r.table(split).overall
        lines.append(f"| {k} | {_pm(o.mpjpe_mm)} | {_pm(o.pa_mpjpe_mm)} | {_pm(o.mpjae_deg)} | {o.frames:,} | "
                     f"{PAPER_TABLE7.get(k, '-')} |")
    return lines


def denoise_table(results: dict[str, Any]) -> list[str]:
    """Supplement Table 10 layout: rows all / avail / miss, one column per model, cells
    MPJPE / PA-MPJPE / MPJAE (mean ± std) and the frame count."""
    from empose_core.evaluate.metrics import SPLITS

    names = {"all": "all", "avail": "available (`avail`)", "miss": "missing (`miss`)"}
    lines = ["| frames | " + " | ".join(results) + " |", "|---|" + "---|" * len(results)]
    for s in SPLITS:
        cells = []
        for r in results.values():
            o = r.table(s).overall
            cells.append(f"{_pm(o.mpjpe_mm)} / {_pm(o.pa_mpjpe_mm)} / {_pm(o.mpjae_deg)} ({o.frames:,} frames)")
        lines.append(f"| {names[s]} | " + " | ".join(cells) + " |")
    return lines


def _first_of(results: dict[str, Any], kind: str, sensors: int) -> str | None:
    for k, r in results.items():
        if r.model["kind"] == kind and int(r.model["sensors"]) == sensors:
            return k
    return None


def targets_section(main: dict[str, Any], protocol: str) -> list[str]:
    from empose_core.evaluate.targets import (TARGET_SPLIT, check_targets, common_mpjpe, scores_from_evaluations,
                                              targets_markdown)

    rows = check_targets(scores_from_evaluations(main, TARGET_SPLIT),
                         pair=lambda a, b: common_mpjpe(main[a], main[b], TARGET_SPLIT))
    counts = {s: sum(r.status == s for r in rows) for s in ("PASS", "FAIL", "N/A")}
    return ["## Targets (issue #4, \"Must show\")", "",
            f"Computed from the results below: protocol `{protocol}`, split `{TARGET_SPLIT}` (frames without a "
            "missing sensor; under `deploy` the model's own sensors). Models are found by kind and sensor count "
            "among the main models; each comparison uses only the frames both models were evaluated on (the "
            "optimisation baseline runs on a frame subsample). N/A = the model was not evaluated.", "",
            targets_markdown(rows).rstrip(), "",
            f"{counts['PASS']} PASS, {counts['FAIL']} FAIL, {counts['N/A']} N/A.", ""]


def _section(protocol: str, evaluated: Sequence[tuple[ModelSpec, Any]], out_md: Path, img_dir: Path, data: str
             ) -> list[str]:
    from empose_core.evaluate.metrics import SPLITS
    from empose_core.evaluate.plots import write_evaluation_plots
    from empose_core.evaluate.protocol import DEFAULT_SPLIT
    from empose_core.evaluate.tables import comparison_table

    split = DEFAULT_SPLIT[protocol]
    group = {g: {s.label: r for s, r in evaluated if s.group == g} for g in GROUPS}
    main = group["main"]
    lines = [f"## Protocol `{protocol}`", "",
             "Reproduce the numbers of this section (tables label models by their argument; the plots come from "
             "the command at the top):", "", "```"]
    lines += _commands(data, protocol, evaluated)
    lines += ["```", ""]
    if main:
        lines += [f"### Comparison (paper Table 2 style, split `{split}`)", "",
                  "Mean ± pooled std over (frame, joint) entries; MPJPE/PA-MPJPE in mm, MPJAE in degrees, jitter in "
                  "m/s³.", ""]
        lines += [comparison_table({k: r.table(split) for k, r in main.items()}, digits=1).rstrip(), ""]
        lines += _sampling_notes(main)
        lines += ["### Frame splits (supplement Table 10: `all` = `avail` + `miss`)", ""]
        lines += [comparison_table({f"{k} [{s}]": r.table(s) for k, r in main.items() for s in SPLITS},
                                   digits=1).rstrip(), ""]
    if group["ablation"]:
        lines += ["### Ablation (supplement Table 7 style, split `avail`)", "",
                  "Our numbers are on the synthetic test set; the last column is the paper's, on the real EM-POSE "
                  "data (paper protocol), for orientation only.", ""]
        lines += ablation_table(group["ablation"], "avail") + [""]
        lines += _sampling_notes(group["ablation"])
    if group["denoise"]:
        ref = _first_of(main, "lgd_rnn", 12)
        cols = ({ref: main[ref]} if ref else {}) | group["denoise"]
        lines += ["### Missing sensors (supplement Table 10 style)", "",
                  "MPJPE / PA-MPJPE [mm] / MPJAE [deg], mean ± pooled std"
                  + (f"; `{ref}` is the main 12-sensor LGD RNN." if ref else
                     "; no 12-sensor LGD RNN among the main models to compare with."), ""]
        lines += denoise_table(cols) + [""]
        lines += _sampling_notes(cols)
    for k, r in main.items():
        m = r.model
        lines += [f"### {k}: per sequence ({protocol}, split `{split}`)", "",
                  f"{m['kind']}, {m['sensors']} sensors, `{m['normalisation']}` normalisation, "
                  f"{m['parameters']:,} parameters" + (f"; {_sampling(r)}" if _sampling(r) else "")
                  + ("; " + "; ".join(r.warnings) if r.warnings else "") + ".",
                  "", "```", r.table(split).to_text(digits=4, include_jitter=False).rstrip(), "```", ""]
    if main:
        paths = write_evaluation_plots(main, img_dir / protocol, split=split)
        lines += ["Plots (main models):", ""]
        lines += [f"![{p.stem}]({_rel(p, out_md.parent)})" for p in paths]
    return lines + [""]


def _evaluate_protocol(specs: Sequence[ModelSpec], seqs: list, data: str, protocol: str,
                       strides: tuple[int | None, dict[str, int]], max_frames: tuple[int | None, dict[str, int]]
                       ) -> list[tuple[ModelSpec, Any]]:
    """Every spec evaluated under ``protocol``; one evaluation per distinct (model, stride, max_frames)."""
    from empose_core.evaluate.protocol import evaluate_model, load_model

    cache: dict[tuple[str, int, int | None], Any] = {}
    out = []
    for spec in specs:
        est, info = load_model(spec.model, protocol=protocol)
        kind = est.cfg.kind
        default_stride = strides[0] if strides[0] is not None else (
            DEFAULT_OPTIMISATION_STRIDE if kind == "optimisation" else 1)
        stride = strides[1].get(spec.label, default_stride)
        maxf = max_frames[1].get(spec.label, max_frames[0])
        key = (spec.model, stride, maxf)
        if key not in cache:
            note = f" ({'stride ' + str(stride) if stride > 1 else 'every frame'}" + (
                f", first {maxf} frames)" if maxf else ")")
            print(f"make_results: {protocol}: evaluating {spec.label} = {spec.model}{note} ...", file=sys.stderr,
                  flush=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # recorded in .warnings and printed below
                r = evaluate_model(est, seqs, label=spec.label, protocol=protocol, checkpoint=info.get("path"),
                                   data=data, frame_stride=stride, max_frames=maxf)
            for w in r.warnings:
                print(f"make_results: warning: {w}", file=sys.stderr)
            print(f"make_results: {protocol}: {spec.label} took {r.seconds:.1f} s", file=sys.stderr, flush=True)
            cache[key] = r
        r = cache[key]
        out.append((spec, r if r.label == spec.label else dataclasses.replace(r, label=spec.label)))
    return out


def _usable(specs: Sequence[ModelSpec]) -> list[ModelSpec]:
    from empose_core.errors import EmposeError
    from empose_core.evaluate.protocol import load_model

    ok, tried = [], {}
    for s in specs:
        if s.model not in tried:
            try:
                load_model(s.model)
                tried[s.model] = True
            except EmposeError as exc:
                print(f"make_results: skipping model {s.model!r}: {exc}", file=sys.stderr)
                tried[s.model] = False
        if tried[s.model]:
            ok.append(s)
    return ok


def _parse_args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", metavar="[LABEL=]MODEL",
                    help="main models (default: all shipped checkpoints and " + ", ".join(DEFAULT_BASELINES) + ")")
    ap.add_argument("--ablation", action="append", default=[], metavar="LABEL=MODEL",
                    help="a row of the Table-7-style ablation table (repeatable)")
    ap.add_argument("--denoise", action="append", default=[], metavar="LABEL=MODEL",
                    help="a model compared with the main 12-sensor LGD RNN in the Table-10-style section (repeatable)")
    ap.add_argument("--frame-stride", action="append", default=[], metavar="[LABEL=]N",
                    help=f"evaluate every N-th frame (repeatable; default: {DEFAULT_OPTIMISATION_STRIDE} for the "
                         "optimisation baseline, 1 for learned models)")
    ap.add_argument("--max-frames", action="append", default=[], metavar="[LABEL=]N",
                    help="only the first N frames of each sequence (repeatable; default: whole sequences)")
    ap.add_argument("--data", default=DEFAULT_DATA, help=f"EM-POSE-format folder (default {DEFAULT_DATA}; "
                    "simulated when missing)")
    ap.add_argument("--out", default=str(REPO / "docs" / "results.md"), help="Markdown file to write")
    ap.add_argument("--img-dir", default=None, help="folder for the plots (default: <out dir>/img/results)")
    ap.add_argument("--protocols", default="deploy",
                    help="comma-separated protocols (default deploy; 'paper,deploy' adds the paper protocol)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    return ap.parse_args(argv)


def _specs(args: argparse.Namespace) -> list[ModelSpec]:
    from empose_core.models.checkpoint import shipped_checkpoints

    main_names = args.models or [*shipped_checkpoints(), *DEFAULT_BASELINES]
    specs = [parse_spec(m, "main") for m in main_names]
    specs += [parse_spec(m, "ablation") for m in args.ablation]
    specs += [parse_spec(m, "denoise") for m in args.denoise]
    seen: dict[str, ModelSpec] = {}
    out = []
    for s in specs:
        prev = seen.get(s.label)
        if prev is not None and prev.model != s.model:
            raise UsageError(f"label {s.label!r} names two models ({prev.model!r} and {s.model!r}); "
                             "give one of them another label with LABEL=MODEL")
        if prev is not None and prev.group == s.group:
            continue  # the same model twice in one group
        seen.setdefault(s.label, s)
        out.append(s)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parse_args(argv)

    import torch

    from empose_core.errors import EmposeError
    from empose_core.evaluate.protocol import PROTOCOLS, load_sequences

    protocols = [p.strip() for p in args.protocols.split(",") if p.strip()]
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad or not protocols:
        print(f"make_results: unknown protocol(s) {bad}; valid: {list(PROTOCOLS)}", file=sys.stderr)
        return 2
    if args.threads < 1:
        print(f"make_results: --threads must be positive, got {args.threads}", file=sys.stderr)
        return 2
    try:
        specs = _specs(args)
        labels = {s.label for s in specs}
        strides = parse_per_model(args.frame_stride, labels, "--frame-stride")
        max_frames = parse_per_model(args.max_frames, labels, "--max-frames")
    except (UsageError, EmposeError) as exc:
        print(f"make_results: {exc}", file=sys.stderr)
        return 2
    data = Path(args.data)
    out_md = Path(args.out)
    img_dir = Path(args.img_dir) if args.img_dir else out_md.parent / "img" / "results"
    _ensure_data(data)
    usable = _usable(specs)
    if not usable:
        print("make_results: none of the models could be loaded; nothing written", file=sys.stderr)
        return 1

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    sections: dict[str, list[tuple[ModelSpec, Any]]] = {}
    t0 = time.perf_counter()
    try:
        seqs = load_sequences(data)
        for protocol in protocols:
            sections[protocol] = _evaluate_protocol(usable, seqs, data.as_posix(), protocol, strides, max_frames)
    except EmposeError as exc:
        print(f"make_results: {exc}", file=sys.stderr)
        return 2
    finally:
        torch.set_num_threads(prev_threads)
    elapsed = time.perf_counter() - t0

    lines = ["# Results on the synthetic test set", "",
             f"Generated by `python tools/make_results.py {shlex.join(argv)}` ({elapsed / 60:.1f} min with "
             f"{args.threads} torch thread(s)); do not edit by hand.", "",
             f"Data: `{data.as_posix()}`, {len(seqs)} sequences, {sum(s.num_frames for s in seqs):,} frames. The "
             f"synthetic test set is written by `empose simulate {' '.join(SIM_ARGS)} --out {DEFAULT_DATA}` "
             "(synthetic motion and sensors in the EM-POSE file format, not the real EM-POSE recordings; held-out "
             "subjects never used for training or model selection). Protocols, splits and metric definitions: "
             "[evaluation.md](evaluation.md), [metrics.md](metrics.md).", ""]
    skipped = sorted({s.model for s in specs} - {s.model for s in usable})
    if skipped:
        lines += [f"Skipped (could not be loaded): {', '.join(f'`{n}`' for n in skipped)}.", ""]
    target_protocol = "deploy" if "deploy" in sections else protocols[0]
    main_results = {s.label: r for s, r in sections[target_protocol] if s.group == "main"}
    lines += targets_section(main_results, target_protocol)
    lines += [f"## Models (protocol `{target_protocol}`)", ""] + _models_table(sections[target_protocol]) + [""]
    for protocol in protocols:
        lines += _section(protocol, sections[protocol], out_md, img_dir, data.as_posix())
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(lines).rstrip() + "\n")
    print(f"make_results: wrote {out_md} and plots in {img_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
