"""``empose model info|export|combine``: inspect a config or checkpoint, export it for shipping, or combine
the two stages of the two-stage denoiser into one checkpoint."""
from __future__ import annotations

import argparse
import json
from typing import Any

EPILOG = """\
examples:
  empose model info --config lgd_rnn_6            # 5,739,682: the mask input adds 18,432
  empose model info --config paper_lgd_rnn_6      # the reference: 5,721,250 trainable parameters
  empose model info --checkpoint runs/lgd6/checkpoints/best --json
  empose model export --checkpoint runs/lgd6/checkpoints/best --out empose_core/assets/models/lgd_rnn_6 --float16
  empose model combine --mapper runs/map12/checkpoints/best --ik runs/ik12/checkpoints/best \
                       --out empose_core/assets/models/two_stage_12 --float16
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("model", help="inspect or export estimator models (configs, checkpoints)",
                              description="Inspect or export estimator models.", epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(title="actions", metavar="ACTION")
    info = sub.add_parser("info", help="parameter count and architecture summary",
                          description="Parameter count and architecture summary of a config or a checkpoint.",
                          epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = info.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", metavar="NAME|FILE", help="a shipped config name or a YAML file")
    src.add_argument("--checkpoint", metavar="DIR|NAME", help="a checkpoint directory or shipped model name")
    info.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                      help="override a config value (with --config), e.g. --set model.hidden=256")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=run_info)
    exp = sub.add_parser("export", help="copy a checkpoint for shipping (float16 weights, no train state)",
                         description="Copy a checkpoint without its train state, optionally with float16 weights.")
    exp.add_argument("--checkpoint", required=True, metavar="DIR|NAME", help="the checkpoint to export")
    exp.add_argument("--out", required=True, metavar="DIR", help="the new checkpoint directory")
    exp.add_argument("--float16", action="store_true", help="store the weights as float16 (about half the size)")
    exp.set_defaults(func=run_export)
    comb = sub.add_parser("combine", help="combine a joint mapper and an IK into one two-stage checkpoint",
                          description="Combine the two independently trained stages of the two-stage denoiser "
                          "(a joint_mapper and an lgd_ik checkpoint) into one 'two_stage' checkpoint that "
                          "empose eval, the streaming estimator and the ROS nodes load by name or path.",
                          epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    comb.add_argument("--mapper", required=True, metavar="DIR|NAME", help="the joint_mapper checkpoint")
    comb.add_argument("--ik", required=True, metavar="DIR|NAME", help="the lgd_ik checkpoint")
    comb.add_argument("--out", required=True, metavar="DIR", help="the new checkpoint directory")
    comb.add_argument("--float16", action="store_true", help="store the weights as float16 (about half the size)")
    comb.set_defaults(func=run_combine)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _architecture(est) -> list[str]:
    lines = []
    for name, module in est.net.named_children():
        n = sum(p.numel() for p in module.parameters() if p.requires_grad)
        first = repr(module).splitlines()[0]
        lines.append(f"  {name:<14} {n:>12,}  {first if len(first) < 90 else first[:87] + '...'}")
    return lines


def info_dict(args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from empose_core.config import merge, parse_overrides, to_dict

    if args.checkpoint is not None:
        from empose_core.models.checkpoint import load_checkpoint

        est, meta = load_checkpoint(args.checkpoint)
        extra = {"checkpoint": meta["path"], "training": meta.get("training"), "weights": meta.get("weights"),
                 "empose_version": meta.get("empose_version")}
    else:
        from empose_core.models.estimator import Estimator
        from empose_core.train.trainer import experiment_from_dict, load_config_dict

        cfg = experiment_from_dict(merge(load_config_dict(args.config), parse_overrides(args.overrides)))
        est = Estimator(cfg.model)
        extra = {"config": args.config}
    d = est.summary()
    d["model"] = to_dict(est.cfg)
    d.update(extra)
    return d, est


def run_info(args: argparse.Namespace) -> int:
    d, est = info_dict(args)
    if args.json:
        print(json.dumps(d, indent=2, default=str))
        return 0
    c = est.cfg
    print(f"{c.kind}, {c.sensors} sensors, {c.normalisation} normalisation, input {d['input_dim']} "
          f"(positions {c.use_positions}, orientations {c.use_orientations}, mask {c.use_mask})")
    print(f"trainable parameters: {d['parameters']:,} (the body model is not part of the network)")
    if c.is_lgd:
        print(f"LGD: N={c.num_iterations} steps of size {c.step_size}, MLP hidden {c.hidden} x {c.num_blocks} blocks, "
              + (f"LSTM {c.rnn_layers}x{c.rnn_hidden}" if c.kind == "lgd_rnn" else "per-frame MLP init"))
    print("parts:")
    for line in _architecture(est):
        print(line)
    if "checkpoint" in d:
        tr = d.get("training") or {}
        print(f"checkpoint: {d['checkpoint']} (step {tr.get('step')}, weights {d['weights'].get('dtype')})")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from empose_core.models.checkpoint import export_checkpoint

    path = export_checkpoint(args.checkpoint, args.out, dtype="float16" if args.float16 else "float32")
    print(f"wrote {path}")
    return 0


def run_combine(args: argparse.Namespace) -> int:
    from empose_core.models.checkpoint import save_checkpoint
    from empose_core.models.two_stage import combine_two_stage

    est, training = combine_two_stage(args.mapper, args.ik)
    path = save_checkpoint(args.out, est, training=training, dtype="float16" if args.float16 else "float32")
    print(f"wrote {path} (two_stage, {est.cfg.sensors} sensors, {est.num_parameters:,} parameters)")
    return 0
