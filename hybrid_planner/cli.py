"""The ``hybrid-planner`` command line.

Each subcommand lives in the module that does the work; this file only wires them up,
importing a module when its subcommand runs so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

# subcommand -> (module, one-line help). Each module defines add_arguments(parser) and run(args) -> int.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hybrid_planner.demo", "show the scene, sampled targets, an IK solution and sphere clearances"),
    "viz": ("hybrid_planner.viz.cli", "show a dataset episode or an evaluation run in Meshcat"),
    "eval": ("hybrid_planner.evaluation.cli", "closed-loop evaluation in PyBullet"),
    "data": ("hybrid_planner.datasets.cli", "generate, verify and export the datasets"),
    "train": ("hybrid_planner.policies.train_cli", "train a diffusion policy"),
    "policy-eval": ("hybrid_planner.policies.eval_cli", "offline open-loop metrics of diffusion policies"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hybrid-planner",
        description="Collision-free motion planning of a Franka Panda beside a second, moving Panda.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


def _version() -> str:
    from . import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    from .errors import HybridPlannerError

    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except HybridPlannerError as exc:
        print(f"hybrid-planner {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hybrid-planner {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
