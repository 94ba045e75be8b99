"""The command line: help, check-ik (formerly demo), and clear errors."""

import json
import subprocess
import sys

from hybrid_planner.cli import main


def test_help_lists_subcommands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "check-ik" in out and "demo" not in out.replace("(was: demo)", "")
    proc = subprocess.run([sys.executable, "-m", "hybrid_planner.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "usage: hybrid-planner" in proc.stdout


def test_check_ik_reaches_targets_and_reports_clearances(tmp_path, capsys):
    path = tmp_path / "check.json"
    assert main(["check-ik", "--seed", "3", "--json", str(path)]) == 0
    res = json.loads(path.read_text())
    assert set(res["phases"]) == {"pick", "place", "retract"}
    for row in res["phases"].values():
        assert row["ik_status"] == "converged"
        assert row["ik_pos_error_mm"] <= 1.0 and row["ik_ang_error_deg"] <= 0.1
        # spheres cover the meshes, so the sphere clearance can't exceed the exact mesh distance
        assert row["sphere_clearance_m"] <= row["mesh_distance_m"] + 1e-3
    # same seed, same result
    capsys.readouterr()
    # the old name still runs it, says it was renamed, and gives the same result
    assert main(["demo", "--seed", "3", "--json", str(tmp_path / "again.json")]) == 0
    err = capsys.readouterr().err
    assert "`demo` is now `check-ik`" in err
    again = json.loads((tmp_path / "again.json").read_text())
    assert [r["q"] for r in again["phases"].values()] == [r["q"] for r in res["phases"].values()]


def test_unknown_scene_is_a_clear_error(capsys):
    assert main(["check-ik", "--scene", "moon"]) == 2
    err = capsys.readouterr().err
    assert "moon" in err and "collision_avoidance" in err


def test_help_imports_none_of_the_heavy_layers():
    # `hybrid-planner --help` stays fast because nothing heavy loads until a subcommand runs
    import subprocess
    import sys

    code = ("import sys, hybrid_planner.cli as c\n"
            "try:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numba', 'pinocchio', 'scipy', 'torch', 'pybullet', 'osqp') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_the_public_names_resolve_lazily_and_refine_stays_the_function():
    import subprocess
    import sys

    code = ("import hybrid_planner.refine, hybrid_planner as h\n"
            "import types; assert callable(h.refine) and not isinstance(h.refine, types.ModuleType)\n"
            "assert all(hasattr(h, n) for n in h.__all__)\n"
            "from hybrid_planner import Planner, plan, refine\n"
            "assert refine is h.refine\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
