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
    "check-ik": ("hybrid_planner.check_ik", "IK and clearances for one episode's sampled targets (was: demo)"),
    "viz": ("hybrid_planner.viz.cli", "show a dataset episode or an evaluation run in Meshcat"),
    "eval": ("hybrid_planner.evaluation.cli", "closed-loop evaluation in PyBullet"),
    "data": ("hybrid_planner.datasets.cli", "generate, verify and export the datasets"),
    "train": ("hybrid_planner.policies.train_cli", "train a diffusion policy"),
    "policy-eval": ("hybrid_planner.policies.eval_cli", "offline open-loop metrics of diffusion policies"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported for its arguments (all of them when None is
    given explicitly through :func:`full_parser`), so ``hybrid-planner --help`` imports none."""
    parser = argparse.ArgumentParser(
        prog="hybrid-planner",
        description="Collision-free motion planning of a Franka Panda beside a second, moving Panda.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if command == "*" or name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def full_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand's arguments (imports every subcommand's module)."""
    return build_parser("*")


def _version() -> str:
    from . import __version__

    return __version__


#: old subcommand names -> the current ones (still accepted, with a note on stderr)
DEPRECATED: dict[str, str] = {"demo": "check-ik"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DEPRECATED:
        new = DEPRECATED[argv[0]]
        print(f"hybrid-planner: `{argv[0]}` is now `{new}` (the old name will go; the library's demo is "
              f"examples/compare_refinement.py)", file=sys.stderr)
        argv[0] = new
    parser = build_parser(argv[0] if argv and argv[0] in SUBCOMMANDS else None)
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
