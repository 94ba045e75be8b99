"""The README demo (examples/compare_refinement.py): its rows, its targets, its output for a newcomer."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo():
    spec = importlib.util.spec_from_file_location("compare_refinement", ROOT / "examples" / "compare_refinement.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _labels(mod, rows):
    return [mod._label(r) for r in rows]


def test_the_default_is_the_short_demo(demo):
    rows = demo.configurations(demo.DEMO_MODELS, demo.DEMO_FORECASTS, full=False, ablation=False)
    assert _labels(demo, rows) == ["linear", "linear+refine(auto)", "linear+refine(library)", "joint-transformer",
                                   "joint-transformer+refine(auto)", "joint-transformer+refine(library)"]
    assert demo.DEFAULT_PLANNER_LABEL in _labels(demo, rows)  # Planner(): linear + refinement + auto
    assert demo.DEMO_EPISODES == 10


def test_ablation_and_full_keep_the_old_rows(demo):
    from hybrid_planner.evaluation.planners import MODELS

    abl = _labels(demo, demo.configurations(list(MODELS), list(demo.ALL_FORECASTS), full=False))
    assert abl[0] == "expert" and len(abl) == 1 + 5 * 6 + 4  # expert, 5 proposals x (raw + 5 forecasts), blending
    assert {"linear+noblend", "linear+blendall", "joint-transformer+noblend", "joint-transformer+blendall"} <= set(abl)
    full = _labels(demo, demo.configurations(list(MODELS), list(demo.ALL_FORECASTS), full=True))
    assert set(abl) < set(full) and "cartesian-unet+noblend" in full and "linear+refine(auto)+replan1" in full
    assert not any("oracle" in x and "replan1" in x for x in full)


def _row(model, refine=False, forecast=None, *, ok=1.0, err_cm=0.1, **kw):
    return {"model": model, "refine": refine, "forecast": forecast, "blend": True, "blend_smooth": False,
            "replan_every": 8, "available": True, "episodes": 10, "success_rate": ok, "success_rate_mesh": ok,
            "success_rate_both": ok, "success_rate_both_substep": ok, "certified_fraction": 0.9,
            "pos_err_cm": dict.fromkeys(("pick", "place", "retract", "avg"), err_cm),
            "ang_err_deg": dict.fromkeys(("pick", "place", "retract", "avg"), 0.1),
            "limit_violations": {"vel": 0, "acc": 0, "jerk": 0}, "plan_ms": {"median": 20.0, "p95": 60.0},
            "plan_calls_fallback_stop": 0, **kw}


def test_oracle_rows_never_count_toward_a_target(demo):
    rows = [_row("linear", True, "oracle"), _row("linear", True, "auto", ok=0.5), _row("joint-transformer", ok=0.9)]
    lines = demo.target_checks(rows)
    oracle = next(x for x in lines if "refine(oracle)" in x)
    assert "reference only" in oracle and "knows the future" in oracle
    assert "met" not in oracle.replace("not counted", "")
    assert "**not met**" in next(x for x in lines if "refine(auto)" in x)
    assert "**met**" in lines[-1]  # the raw model's 90 % meets the thesis's 88.1 %
    assert demo.is_reference(rows[0]) and not demo.is_reference(rows[1]) and demo.is_reference(_row("expert"))
    assert demo.text_main(rows).splitlines()[3].startswith("linear+refine(oracle) *")


def test_tables_are_narrow_and_every_label_is_defined(demo, tmp_path):
    rows = [_row("expert"), _row("linear", ok=0.6), _row("linear", True, "auto"), _row("linear", True, "oracle"),
            _row("joint-transformer", ok=0.3), _row("joint-transformer", True, "library"),
            {**_row("linear"), "blend": False}, {**_row("linear"), "blend_smooth": True},
            {**_row("linear", True, "static"), "replan_every": 1}]
    text = "\n".join([demo.text_main(rows), demo.text_accuracy(rows), demo.text_targets(rows),
                      demo.summary_text(rows, source="dataset x", n_episodes=10, out=tmp_path, fig_paths={},
                                        json_path=tmp_path / "rows.json", md_path=tmp_path / "results.md",
                                        wall_s=100.0, mode="demo")])
    assert max(len(x) for x in text.splitlines()) <= 120
    defined = set(re.findall(r"^  ([\w\-+()*/ %.@]+?): ", text.split("What the labels mean:")[1], re.M))
    for label in {demo._label(r) for r in rows}:
        for part in re.split(r"[+()]", label):
            if part and not part.startswith("refine"):
                assert part in defined, (part, sorted(defined))
    assert {"+refine(F)", "certified", "*", "collision-free %", "final error", "plan ms"} <= defined
    assert "linear+refine(auto)" in text.split("Headline numbers")[1].split("What the labels")[0]


def test_the_demo_runs_end_to_end_and_ends_with_the_summary(demo, tmp_path, capsys):
    """One episode per row (the real demo runs 10): every row runs, the summary is last, the files exist."""
    out = tmp_path / "runs"
    assert demo.main(["--episodes", "1", "--no-mesh", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.rstrip().splitlines()
    assert max(len(x) for x in lines) <= 120
    tail = text.split("Summary\n", 1)[1]
    for label in ("linear+refine(auto)", "joint-transformer+refine(auto)"):
        assert label in tail.split("What the labels")[0]
    assert "oracle" not in text  # the demo shows only forecasts a user can run
    flat = " ".join(tail.split())
    assert f"run files: {out}/" in flat and f"tables: {out / 'results.md'}" in flat
    assert (out / "rows.json").is_file() and (out / "results.md").is_file()
    assert len(list(out.glob("*.json"))) == 6 + 1  # six run files and rows.json
    assert any(p.suffix == ".png" for p in (out / "figures").iterdir())
    assert "Done in" in " ".join(lines[-4:]) and "Load average (1 min)" in tail.split("Done in")[1]
