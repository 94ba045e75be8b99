"""How much of the package's public interface is annotated (issue 16, item 6).

Counts, over every module of ``hybrid_planner`` (by AST, nothing imported), the arguments of public
functions and methods (no leading underscore on the function, its class or its module; ``self`` and
``cls`` not counted; ``*args``/``**kwargs`` counted) and their return annotations.

    python scripts/annotation_coverage.py            # the totals
    python scripts/annotation_coverage.py --missing  # and every unannotated argument
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "hybrid_planner"


def _public_functions(tree: ast.Module):
    def walk(body, private):
        for node in body:
            if isinstance(node, ast.ClassDef):
                yield from walk(node.body, private or node.name.startswith("_"))
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                dunder = node.name.startswith("__") and node.name.endswith("__")
                if not private and (dunder and node.name == "__init__" or not node.name.startswith("_")):
                    yield node

    yield from walk(tree.body, False)


def coverage(package: Path = PACKAGE) -> tuple[int, int, int, int, list[str]]:
    """(annotated arguments, arguments, annotated returns, functions, missing 'file:line name(arg)')."""
    n_arg = n_ann = n_fn = n_ret = 0
    missing: list[str] = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent)
        if any(part.startswith("_") and part != "__init__.py" for part in rel.parts):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in _public_functions(tree):
            a = fn.args
            args = [*a.posonlyargs, *a.args, *a.kwonlyargs, *(x for x in (a.vararg, a.kwarg) if x is not None)]
            for arg in args:
                if arg.arg in ("self", "cls"):
                    continue
                n_arg += 1
                if arg.annotation is not None:
                    n_ann += 1
                else:
                    missing.append(f"{rel}:{fn.lineno} {fn.name}({arg.arg})")
            if fn.name != "__init__":
                n_fn += 1
                n_ret += fn.returns is not None
    return n_ann, n_arg, n_ret, n_fn, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missing", action="store_true", help="list every unannotated public argument")
    args = ap.parse_args(argv)
    n_ann, n_arg, n_ret, n_fn, missing = coverage()
    if args.missing:
        print("\n".join(missing))
    print(f"public arguments annotated: {n_ann}/{n_arg} = {100 * n_ann / max(n_arg, 1):.1f} %")
    print(f"public returns annotated:   {n_ret}/{n_fn} = {100 * n_ret / max(n_fn, 1):.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
