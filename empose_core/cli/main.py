"""Entry point of the ``empose`` command.

Each subcommand module exposes ``register(subparsers)``; it adds its parser and sets
``func(args) -> int`` as the default. A module that fails to import (an optional dependency is
missing) is left out of ``--help`` rather than breaking the whole command.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from empose_core import __version__
from empose_core.errors import EmposeError

# Order here is the order in `empose --help`.
SUBCOMMAND_MODULES = [
    "empose_core.cli.body_model",
    "empose_core.cli.bench",
    "empose_core.cli.simulate",
    "empose_core.cli.calibrate",
    "empose_core.cli.em_accuracy",
    "empose_core.cli.train",
    "empose_core.cli.model",
    "empose_core.cli.import_reference",
    "empose_core.cli.eval",
]
# Commands contributed by other packages of this distribution, found by module name so that the
# core never imports them (layering: the core never depends on the ROS adapters). Optional: a missing
# plugin is silently left out.
PLUGIN_MODULES = [
    "empose_ros.cli",  # empose node sensor|estimator (ROS-free DDS runtime)
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="empose",
        description="Full-body pose and shape in real time from sparse electromagnetic (EM) trackers "
        "(EM-POSE, Kaufmann et al., ICCV 2021).",
        epilog="Run 'empose COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"empose {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES + PLUGIN_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError as exc:  # optional dependency missing: keep the rest usable
            if name not in PLUGIN_MODULES:
                print(f"empose: warning: command module {name} unavailable ({exc})", file=sys.stderr)
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except EmposeError as exc:
        print(f"empose: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("empose: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
