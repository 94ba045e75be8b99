"""docs/architecture.md cannot rot silently: every ``hybrid_planner/...`` path and dotted name it (or
the script that draws its PNG) cites exists, its public-layer list is ``hybrid_planner.__all__``, and
its layer table holds for every import statement of the package."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

import hybrid_planner
from hybrid_planner.errors import OptionalDependencyError

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "architecture.md"
SCRIPT = ROOT / "docs" / "img" / "make_architecture.py"
PACKAGE = ROOT / "hybrid_planner"

_PATH = re.compile(r"hybrid_planner/[\w./-]*")
_DOTTED = re.compile(r"(?<![\w/.-])hybrid_planner(?:\.[A-Za-z_]\w*)+")


def _load_script():
    spec = importlib.util.spec_from_file_location("make_architecture", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _texts() -> dict[str, str]:
    script = _load_script()
    boxes = "\n".join([b.title + "\n" + "\n".join(b.lines) for b in script.BOXES] + [script.GROUP_LABEL])
    return {"docs/architecture.md": PAGE.read_text(encoding="utf-8"), "make_architecture.BOXES": boxes}


def cited_paths(text: str) -> set[str]:
    """``hybrid_planner/...`` paths in ``text`` (trailing punctuation dropped)."""
    return {m.group(0).rstrip(".,;:") for m in _PATH.finditer(text)}


def cited_names(text: str) -> set[str]:
    """Dotted ``hybrid_planner.x.y`` names in ``text``."""
    return {m.group(0) for m in _DOTTED.finditer(text)}


def _all_cited_names() -> list[str]:
    return sorted(set().union(*(cited_names(t) for t in _texts().values())))


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start:] if end < 0 else text[start:end]


def resolve(name: str):
    """The object ``name`` names: the longest prefix with a module file is imported, the rest looked up
    with getattr (so lazy package attributes count)."""
    parts = name.split(".")
    k = max(i for i in range(1, len(parts) + 1)
            if (ROOT.joinpath(*parts[:i]).with_suffix(".py")).is_file()
            or (ROOT.joinpath(*parts[:i]) / "__init__.py").is_file())
    obj = importlib.import_module(".".join(parts[:k]))
    for attr in parts[k:]:
        obj = getattr(obj, attr)
    return obj


def test_the_page_cites_paths_and_names():
    texts = _texts()
    assert len(cited_paths(texts["docs/architecture.md"])) > 30
    assert len(cited_names(texts["docs/architecture.md"])) > 30
    assert cited_paths(texts["make_architecture.BOXES"]) and cited_names(texts["make_architecture.BOXES"])
    # every stage box of the picture names a module file
    for box in _load_script().BOXES:
        assert cited_paths("\n".join(box.lines)), box.key


def test_every_cited_path_exists():
    missing = sorted(f"{where}: {p}" for where, text in _texts().items() for p in cited_paths(text)
                     if not (ROOT / p).exists())
    assert not missing, missing


def test_the_resolver_refuses_names_that_do_not_exist():
    with pytest.raises(AttributeError):
        resolve("hybrid_planner.planner.NoSuchThing")
    with pytest.raises(AttributeError):
        resolve("hybrid_planner.refine.certify.nope")


@pytest.mark.parametrize("name", _all_cited_names())
def test_every_cited_name_exists(name):
    try:
        resolve(name)
    except OptionalDependencyError as exc:
        pytest.skip(f"{name} needs an optional extra: {exc}")
    except ModuleNotFoundError as exc:
        if exc.name and not exc.name.startswith("hybrid_planner"):
            pytest.skip(f"{name} needs {exc.name}")
        raise


def test_public_layer_lists_exactly_the_package_all():
    section = _section(PAGE.read_text(encoding="utf-8"), "## The public layer")
    bullets = "\n".join(ln for ln in section.splitlines() if ln.startswith(("* ", "  ")))
    listed = {t for t in re.findall(r"`([^`]+)`", bullets) if t.isidentifier()}
    assert listed == set(hybrid_planner.__all__), (sorted(listed - set(hybrid_planner.__all__)),
                                                   sorted(set(hybrid_planner.__all__) - listed))


# ---------------------------------------------------------------------------- layers


def parse_layers(text: str) -> dict[str, int]:
    """``{module or package: layer}`` from the page's layer table."""
    layers = {}
    for line in _section(text, "## Layers").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and re.match(r"\d+\b", cells[0]):
            for name in re.findall(r"`(hybrid_planner(?:\.\w+)*)`", cells[1]):
                assert name not in layers, f"{name} is listed twice"
                layers[name] = int(re.match(r"\d+", cells[0]).group(0))
    return layers


def layer_of(module: str, layers: dict[str, int]) -> int | None:
    """The layer of ``module``: its own entry, else its longest listed package (``hybrid_planner``
    itself covers only the package's ``__init__``)."""
    best = None
    for name, layer in layers.items():
        covers = module == name or (name != "hybrid_planner" and module.startswith(name + "."))
        if covers and (best is None or len(name) > len(best[0])):
            best = (name, layer)
    return None if best is None else best[1]


def package_modules() -> dict[str, Path]:
    mods = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _is_module(name: str) -> bool:
    parts = name.split(".")
    return ROOT.joinpath(*parts).with_suffix(".py").is_file() or (ROOT.joinpath(*parts) / "__init__.py").is_file()


def internal_imports(module: str, path: Path) -> set[str]:
    """Every ``hybrid_planner`` module that ``module`` imports, at module level or inside a function
    (``from .x import name`` counts ``x``, and ``x.name`` too when that is a module)."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "hybrid_planner"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "hybrid_planner":
                continue
            subs = {f"{target}.{a.name}" for a in node.names if _is_module(f"{target}.{a.name}")}
            out |= subs if (subs and not node.module) else subs | {target}
    out.discard(module)
    return out


def test_layer_table_parses():
    layers = parse_layers(PAGE.read_text(encoding="utf-8"))
    assert set(layers.values()) == {0, 1, 2, 3, 4}
    assert layer_of("hybrid_planner.refinement.scp", layers) == 2
    assert layer_of("hybrid_planner.refinement._kernels", layers) == 0
    assert layer_of("hybrid_planner.policies.train_cli", layers) == 4
    assert layer_of("hybrid_planner", layers) == 4 and layer_of("hybrid_planner.nope", layers) is None


def test_every_module_has_a_layer():
    layers = parse_layers(PAGE.read_text(encoding="utf-8"))
    unlisted = sorted(m for m in package_modules() if layer_of(m, layers) is None)
    assert not unlisted, f"add these modules to the layer table of docs/architecture.md: {unlisted}"


def test_imports_go_to_the_same_or_a_lower_layer():
    layers = parse_layers(PAGE.read_text(encoding="utf-8"))
    up = []
    for module, path in package_modules().items():
        mine = layer_of(module, layers)
        for target in sorted(internal_imports(module, path)):
            theirs = layer_of(target, layers)
            if mine is not None and theirs is not None and theirs > mine:
                up.append(f"{module} (layer {mine}) imports {target} (layer {theirs})")
    assert not up, up


def test_an_upward_import_would_be_caught(tmp_path):
    fake = tmp_path / "fake.py"
    fake.write_text("def f():\n    from .planner import Planner\n")
    layers = parse_layers(PAGE.read_text(encoding="utf-8"))
    targets = internal_imports("hybrid_planner.robot", fake)
    assert targets == {"hybrid_planner.planner"}
    assert layer_of("hybrid_planner.planner", layers) > layer_of("hybrid_planner.robot", layers)


def test_planner_import_loads_no_optional_extra():
    heavy = ("torch", "diffusers", "matplotlib", "meshcat", "pandas", "pyarrow", "pybullet")
    code = ("import sys, hybrid_planner.planner, hybrid_planner.refine, hybrid_planner.forecast; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "", f"importing the planner loaded {out.stdout.strip()}"


# ---------------------------------------------------------------------------- picture and links


def test_figure_layout_has_no_overlaps_and_matches_the_committed_png(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    script = _load_script()
    out = script.draw(tmp_path / "a.png")  # draw() runs check_layout and raises on overlaps
    with Image.open(out) as fresh, Image.open(ROOT / "docs" / "img" / "architecture.png") as committed:
        assert fresh.size == committed.size, "docs/img/architecture.png is stale: run docs/img/make_architecture.py"


def test_check_layout_refuses_overlapping_boxes():
    script = _load_script()
    lay = script.Layout({"a": (1.0, 1.0, 2.0, 1.0), "b": (2.5, 1.5, 2.0, 1.0)}, (10.0, 10.0, 1.0, 1.0), 20.0, 20.0)
    with pytest.raises(ValueError, match="closer"):
        script.check_layout(lay)


def test_links_resolve_and_readme_links_the_page():
    text = PAGE.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        assert (PAGE.parent / target).exists(), target
    assert "(docs/architecture.md)" in (ROOT / "README.md").read_text(encoding="utf-8")
