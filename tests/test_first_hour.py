"""Issue 17, the first hour of a new user: ``print(result)``, ``Planner.warmup()``, observations from
joint states, errors that name the field and the part, the policy-name hint, the README snippet,
setup.sh's "already installed" check, generated pages without machine paths, the page's file mode."""

from __future__ import annotations

import importlib.util
import os
import re
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hybrid_planner import HOME_Q, Observation, Planner
from hybrid_planner.datasets import load_dataset
from hybrid_planner.errors import InputError, NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot.mesh_distance import apply_placement_spheres
from hybrid_planner.planner import POLICY_NAMES, LinearInterpolationPolicy, PlanResult
from hybrid_planner.robot import load_panda
from hybrid_planner.scenes import ghost_step_index
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ds():
    return load_dataset("collision_avoidance")


@pytest.fixture(scope="module")
def ep(ds):
    return int(ds.split("eval")[0])


@pytest.fixture(scope="module")
def obs(ds, ep):
    return Observation.from_history(ds.history(ep, 0, t=0))


@pytest.fixture(scope="module")
def planner():
    return Planner(deadline_s=None)  # no deadline: results do not depend on the machine's speed


# ============================================================================ print(result)
def test_print_result_is_a_short_summary_of_the_real_values(planner, obs):
    res = planner.plan(obs)
    text = str(res)
    lines = text.splitlines()
    assert 8 <= len(lines) <= 15 and max(map(len, lines)) <= 120, text
    assert lines[0].startswith(f"PlanResult: {res.status}")
    cert = res.certificate
    assert f"certified: {'yes' if res.certified else 'no'}" in text
    assert f"safe: {'yes' if res.safe else 'no'}" in text
    a = cert.assumption
    assert f"over steps {a.first_step}..{a.last_step}" in text and f"{a.margin_m * 100:.2f} cm" in text
    assert f"forecast: {res.forecast}" in text and res.forecast == "library"
    for stage in ("diffusion", "ik", "forecast", "refine", "stop"):
        assert f"{stage} {res.timings[stage + '_s'] * 1e3:.1f}" in text
    assert f"total {res.timings['total_s'] * 1e3:.1f}" in text
    assert f"out of time: {'yes' if res.out_of_time else 'no'}" in text
    assert f"final target error: {cert.target_pos_err_m * 1e3:.2f} mm" in text
    assert f"least clearance: {cert.min_clearance_m * 100:.2f} cm" in text
    # printing never runs the reachable-set check; once it ran, the summary reports it
    assert "reachable_safe: not computed" in text and "reachable" not in res.__dict__
    safe = res.reachable_safe
    assert f"reachable_safe: {'yes' if safe else 'no'}" in str(res)


def test_print_result_without_a_certificate():
    q = np.repeat(HOME_Q[None], 34, axis=0)
    res = PlanResult(q, "proposal_failed", False, "the policy returned no finite proposal", None, None, None,
                     {"diffusion_s": 0.001, "total_s": 0.002}, np.zeros((34, 0, 4)))
    text = str(res)
    assert "PlanResult: proposal_failed" in text and "certified: no" in text
    assert "diffusion 1.0" in text and "total 2.0" in text and "no finite proposal" in text


def test_readme_snippet_runs_as_a_script_and_prints(tmp_path):
    readme = (ROOT / "README.md").read_text()
    code = re.findall(r"```python\n(.*?)```", readme, re.S)[0]
    assert "print(result)" in code and ".warmup()" in code and "Observation.from_state(" in code
    script = tmp_path / "snippet.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert "'init_s':" in out and "'total_s':" in out  # the warm-up's cold cost
    assert "PlanResult: " in out and "forecast: library" in out and "time (ms):" in out
    assert out.strip().splitlines()[-1] in ("certified", "fallback_stop", "uncertified_target", "uncertified_collision",
                                            "uncertified_limits", "infeasible", "solver_failed")


# ============================================================================ warmup
def test_warmup_reports_the_cold_cost_and_changes_no_plan(obs):
    cold = Planner(deadline_s=None)
    before = cold.plan(obs)
    warm = Planner(deadline_s=None)
    assert warm.warmup_timings is None and warm.init_s > 0
    w = warm.warmup()
    assert set(w) == {"init_s", "plan_s", "reachable_s", "total_s"}
    assert w["init_s"] == warm.init_s and w["plan_s"] > 0 and w["reachable_s"] >= 0
    assert w["total_s"] == pytest.approx(w["init_s"] + w["plan_s"] + w["reachable_s"], abs=5e-3)
    assert warm.warmup_timings == w
    after = warm.plan(obs)
    np.testing.assert_array_equal(after.q, before.q)
    assert after.status == before.status and after.reachable_safe == before.reachable_safe
    # warming with one's own observation
    w2 = warm.warmup(obs)
    assert w2["init_s"] == warm.init_s and w2["plan_s"] > 0
    with pytest.raises(InputError, match="obs"):
        warm.warmup("not an observation")


# ============================================================================ Observation.from_state
def _ghost_joints(ds, ep, step):
    g = ds.ghost_source.arrays["q"][int(ds.arrays["ghost_episode"][ep])].astype(float).reshape(-1, 7)
    return g[ghost_step_index(step, int(ds.arrays["ghost_offset"][ep]), g.shape[0])]


def test_from_state_builds_the_datasets_observation_from_joints(ds, ep, obs):
    q_now = ds.arrays["q"][ep, 0, 0].astype(float)
    other_q = _ghost_joints(ds, ep, 0)
    mine = Observation.from_state(q_now, obs.target, other_q, placement=ds.placement)
    assert mine.t == 0
    np.testing.assert_allclose(mine.ghost_spheres, obs.ghost_spheres, atol=1e-6)
    np.testing.assert_allclose(mine.ghost_spheres[0], ds.ghost_spheres_episode(ep)[0], atol=1e-9)
    np.testing.assert_allclose(mine.panda_spheres, obs.panda_spheres, atol=1e-6)
    np.testing.assert_allclose(mine.ee_pose, obs.ee_pose, atol=1e-6)
    np.testing.assert_allclose(mine.history, obs.history, atol=1e-6)
    # several executed steps, the other arm's history before them, our own joints before them
    qs = ds.arrays["q"][ep, 0, :4].astype(float)
    others = np.stack([_ghost_joints(ds, ep, s) for s in range(4)])
    before = np.stack([HOME_Q, HOME_Q])
    later = Observation.from_state(qs, obs.target, others, other_history=before, q_history=before)
    assert later.t == 3 and later.ghost_spheres.shape == (4, 61, 4)
    np.testing.assert_allclose(later.ghost_spheres, ds.ghost_spheres_episode(ep)[:4], atol=1e-9)
    placed_home = apply_placement_spheres(sphere_positions(load_panda(), load_sphere_model("panda"), HOME_Q), "mirror_x")
    np.testing.assert_allclose(later.ghost_before, np.stack([placed_home, placed_home]), atol=1e-12)
    np.testing.assert_array_equal(later.joints_before, before)


def test_from_state_observations_plan_with_the_right_forecast(planner, obs):
    target = obs.target
    mine = Observation.from_state(HOME_Q, target, HOME_Q, placement="mirror_x")
    assert planner.plan(mine).forecast == "library"  # the shipped recordings' placement is recognised
    rot = Observation.from_state(HOME_Q, target, HOME_Q, placement="rotate_180")
    x = rot.ghost_spheres[0, :, :3]
    ref = sphere_positions(load_panda(), load_sphere_model("panda"), HOME_Q)[:, :3]
    np.testing.assert_allclose(x, np.c_[1.0 - ref[:, 0], -ref[:, 1], ref[:, 2]], atol=1e-12)
    committed = Observation.from_state(HOME_Q, target, HOME_Q, other_plan_q=np.repeat(HOME_Q[None], 35, axis=0))
    assert committed.other_plan.shape == (35, 61, 4)
    assert planner.plan(committed).forecast == "committed"


@pytest.mark.parametrize("kwargs, error, field, words", [
    (dict(q=np.r_[HOME_Q[:3], 0.5, HOME_Q[4:]]), OutOfRangeError, "q", "joint 4 = 0.5000 rad"),
    (dict(q=np.full(7, 10.0)), OutOfRangeError, "q", "joint 1 = 10.0000 rad"),
    (dict(q=np.zeros(6)), ShapeError, "q", "(7,)"),
    (dict(q=np.r_[np.nan, HOME_Q[1:]]), NonFiniteError, "q", "joint 1"),
    (dict(other_q=np.full(7, np.nan)), NonFiniteError, "other_q", "the other arm's joints"),
    (dict(other_q=np.full(7, 10.0)), OutOfRangeError, "other_q", "joint 1 = 10.0000 rad"),
    (dict(other_q=np.zeros((2, 7))), ShapeError, "other_q", "one row per row of q"),
    (dict(other_history=np.full((2, 7), 10.0)), OutOfRangeError, "other_history", "at step 0"),
    (dict(q_history=np.zeros((2, 6))), ShapeError, "q_history", "(N, 7)"),
    (dict(other_plan_q=np.repeat(HOME_Q[None], 10, axis=0)), ShapeError, "other_plan_q", "at least 34 rows"),
    (dict(target_pose=[0.5, 0.0, 0.3, 1.0, 1.0, 0.0, 0.0]), InputError, "target_pose", "unit norm"),
    (dict(target_pose=[0.5, np.nan, 0.3, 1.0, 0.0, 0.0, 0.0]), NonFiniteError, "target_pose", "NaN"),
    (dict(placement="mirror_y"), UnknownNameError, "placement", "mirror_x"),
])
def test_from_state_validates_at_construction_naming_the_argument(obs, kwargs, error, field, words):
    args = dict(q=HOME_Q, target_pose=obs.target, other_q=HOME_Q)
    args.update(kwargs)
    with pytest.raises(error) as info:
        Observation.from_state(args.pop("q"), args.pop("target_pose"), args.pop("other_q"), **args)
    assert info.value.field == field and words in str(info.value), str(info.value)


# ============================================================================ from_history
def test_from_history_rejects_a_joint_outside_the_limits_at_construction(ds, ep):
    h = ds.history(ep, 0, t=0).copy()
    h[0, 0] = 10.0
    with pytest.raises(OutOfRangeError) as info:
        Observation.from_history(h)
    assert info.value.field == "history" and "joint 1 = 10.0000 rad" in str(info.value)
    assert "q_executed" not in str(info.value) and "seed_q" not in str(info.value)


@pytest.mark.parametrize("column, part", [(0, "joints (joint 1)"), (8, "ee_pose (y)"), (14, "target (x)"),
                                          (100, "ghost_spheres (sphere 19, r)"), (299, "panda_spheres (sphere 8, z)")])
def test_nan_in_a_history_names_the_part(ds, ep, column, part):
    h = ds.history(ep, 0, t=0).copy()
    h[0, column] = np.nan
    with pytest.raises(NonFiniteError) as info:
        Observation.from_history(h)
    msg = str(info.value)
    assert info.value.field == "history" and part in msg and "index" not in msg, msg


# ============================================================================ policy names
def test_an_unknown_policy_name_lists_the_names_and_hints():
    with pytest.raises(UnknownNameError) as info:
        Planner(policy="joint_unet")
    msg = str(info.value)
    assert all(repr(n) in msg for n in POLICY_NAMES) and "did you mean 'joint-unet'?" in msg
    assert "load_policy" in msg and "sample(history, n, generator)" in msg


def test_an_object_without_sample_or_a_class_gets_a_hint():
    with pytest.raises(InputError) as info:
        Planner(policy=object())
    msg = str(info.value)
    assert info.value.field == "policy" and all(repr(n) in msg for n in POLICY_NAMES)
    assert "object has no sample(history, n, generator)" in msg and "LinearInterpolationPolicy()" in msg
    with pytest.raises(InputError, match=r"the class LinearInterpolationPolicy, not an instance: pass "
                                         r"LinearInterpolationPolicy\(\)"):
        Planner(policy=LinearInterpolationPolicy)


# ============================================================================ viz --html file mode
def test_the_html_page_is_world_readable(tmp_path):
    from hybrid_planner.viz import build_scene, demo_episode
    from hybrid_planner.viz.html import write_html

    page = tmp_path / "sub" / "page.html"
    rep = write_html(build_scene(demo_episode()), page)
    assert stat.S_IMODE(os.stat(page).st_mode) == 0o644
    assert page.stat().st_size == rep.n_bytes and page.read_bytes().startswith(b"<!DOCTYPE html>")
    assert [p.name for p in page.parent.iterdir()] == ["page.html"]  # no temporary file left behind


# ============================================================================ generated pages
def test_generated_results_pages_carry_no_machine_paths():
    for name in ("results.md", "results_forecasts.md"):
        text = (ROOT / "docs" / name).read_text()
        assert str(ROOT) not in text and not re.search(r"(?<![\w.)])/(work|home|tmp|root|Users)/\w", text), name
        assert "- episodes: dataset hybrid_planner/data/datasets/collision_avoidance.npz" in text


def test_the_results_page_writer_makes_paths_relative():
    spec = importlib.util.spec_from_file_location("compare_refinement", ROOT / "examples" / "compare_refinement.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    import hybrid_planner

    pkg = Path(hybrid_planner.__file__).resolve().parent
    src = f"dataset {pkg / 'data' / 'datasets' / 'collision_avoidance.npz'} (eval split, 101 episodes; 5 used)"
    assert mod.repo_relative(src) == "dataset hybrid_planner/data/datasets/collision_avoidance.npz (eval split, 101 episodes; 5 used)"
    assert mod.repo_relative(f"figure at {ROOT / 'docs' / 'img' / 'x.png'}") == "figure at docs/img/x.png"


# ============================================================================ setup
def test_pyproject_licence_is_an_spdx_string():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    req = next(r for r in meta["build-system"]["requires"] if r.startswith("setuptools"))
    assert int(re.search(r">=\s*(\d+)", req).group(1)) >= 77  # SPDX strings need setuptools 77


def _fake_checkout(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the scripts and pyproject.toml with a .venv whose python logs pip calls instead of running them."""
    (tmp_path / "scripts").mkdir()
    for f in ("setup.sh", "system_deps.sh"):
        (tmp_path / "scripts" / f).write_text((ROOT / "scripts" / f).read_text())
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    bin_ = tmp_path / ".venv" / "bin"
    bin_.mkdir(parents=True)
    log = tmp_path / "pip.log"
    (bin_ / "python").write_text(f"""#!/usr/bin/env bash
if [ "${{1:-}}" = "-m" ] && [ "${{2:-}}" = "pip" ]; then echo "$*" >> {log}; exit 0; fi
exec {sys.executable} "$@"
""")
    (bin_ / "python").chmod(0o755)
    (bin_ / "activate").write_text(f'export PATH="{bin_}:$PATH"\n')
    return tmp_path, log


def test_setup_installs_once_then_only_checks(tmp_path):
    repo, log = _fake_checkout(tmp_path)
    env = dict(os.environ, HP_NO_SYSTEM_DEPS="1", HP_TORCH_INDEX_URL="https://download.pytorch.org/whl/cpu")

    def setup():
        proc = subprocess.run(["bash", str(repo / "scripts" / "setup.sh")], capture_output=True, text=True, env=env,
                              timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        calls = log.read_text().splitlines() if log.exists() else []
        log.unlink(missing_ok=True)
        return proc.stdout + proc.stderr, calls

    out, calls = setup()  # no record of an install yet: installs (torch is already importable here)
    assert "installing" in out and any("install -e .[all,cluster]" in c for c in calls), calls
    assert len(out.splitlines()) <= 3, out  # quiet
    out, calls = setup()
    assert calls == [] and "already installed" in out, (out, calls)
    with open(repo / "pyproject.toml", "a") as f:
        f.write("\n# changed\n")
    out, calls = setup()
    assert any("install -e .[all,cluster]" in c for c in calls), calls
    env["HP_REINSTALL"] = "1"
    out, calls = setup()
    assert any("install -e .[all,cluster]" in c for c in calls), calls


def test_setup_passes_the_torch_index_when_torch_is_missing(tmp_path):
    repo, log = _fake_checkout(tmp_path)
    fake = repo / ".venv" / "bin" / "python"
    # a python on which "import torch" fails for the install step only: the guard runs `python -I -c "import torch"`
    fake.write_text(fake.read_text().replace('exec ', 'if [ "${1:-}" = "-I" ] && [ "${3:-}" = "import torch" ]; then '
                                                         'exit 1; fi\nexec ', 1))
    env = dict(os.environ, HP_NO_SYSTEM_DEPS="1", HP_TORCH_INDEX_URL="https://download.pytorch.org/whl/cpu")
    proc = subprocess.run(["bash", str(repo / "scripts" / "setup.sh")], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    calls = log.read_text().splitlines()
    torch_call = next(c for c in calls if "torch==" in c)
    assert "--index-url https://download.pytorch.org/whl/cpu" in torch_call, calls


@pytest.mark.parametrize("forecast", ["oracle", "committed"])
def test_warmup_works_for_the_forecasts_that_need_the_future(forecast):
    from hybrid_planner import Planner

    t = Planner(forecast=forecast).warmup()
    assert t["plan_s"] > 0 and t["total_s"] >= t["plan_s"]
