"""Closed-loop evaluation: PyBullet world, executor (replanning, blending), run files, figures.

Two synthetic episodes (scenes + IK + expert, built once) run end to end.
"""

import json

import numpy as np
import pytest

from hybrid_planner.errors import InputError, OutOfRangeError
from hybrid_planner.evaluation import (EvalConfig, Executor, ReferencePlanner, SimplePlan, load_run, run_config,
                                       synthetic_episodes)
from hybrid_planner.evaluation.sim import PandaSim
from hybrid_planner.robot.mesh_distance import apply_placement
from hybrid_planner.robot import HOME_Q, load_panda


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(2, seed=0)


class RecordingPlanner:
    """Returns the reference plan plus ``0.01 * k`` rad on every joint at its k-th call of the
    phase, and records what it saw."""

    def __init__(self):
        self.seen = []

    def begin_phase(self, episode, phase):
        self.ref = episode.reference_q[phase]
        self.k = 0

    def plan(self, obs):
        self.seen.append((obs.phase, obs.t, obs.joints.shape, obs.ghost_spheres.shape, obs.history.shape))
        q = self.ref + 0.01 * self.k
        q[: obs.t + 1] = obs.joints  # the past is what was executed
        self.k += 1
        return SimplePlan(q=q, timings={"total_s": 0.001})


def test_two_episodes_end_to_end(episodes, tmp_path):
    res = run_config("expert", ReferencePlanner(), episodes, EvalConfig(), out_dir=tmp_path, progress=False)
    s = res.summary
    assert s["episodes"] == 2
    # the expert's plans, executed under position control, stay collision-free and accurate
    assert s["success_rate"] == 1.0 and s["success_rate_mesh"] == 1.0
    assert s["collisions_sphere"] == 0 and s["collisions_mesh"] == 0
    assert s["pos_err_cm"]["avg"] < 0.5 and s["ang_err_deg"]["avg"] < 0.5
    assert s["limit_violations"] == {"vel": 0, "acc": 0, "jerk": 0}
    assert s["plan_ms"]["calls"] == 2 * 3 * 5
    # run file round trip
    js = tmp_path / "expert.json"
    meta = json.loads(js.read_text())
    assert meta["format"] == "hybrid_planner.evaluation.run/1" and meta["placement"] == "mirror_x"
    loaded = load_run(js)
    A = loaded.arrays
    assert A["q"].shape == (2, 3, 34, 7) and A["ghost_spheres"].shape == (2, 3, 34, 61, 4)
    assert A["plans"].shape == (2, 3, 5, 34, 7) and list(A["plan_steps"]) == [0, 8, 16, 24, 32]
    assert loaded.summary == s
    # the metrics come from the simulated joints: close to the plan, but not equal to it
    dev = np.abs(A["q"] - A["reference_q"]).max()
    assert 1e-7 < dev < 5e-3
    # each phase starts where the previous one ended, one held step later (the arm barely moves)
    hold = np.abs(A["q"][:, 1:, 0] - A["q"][:, :-1, -1]).max()
    assert 0.0 < hold < 1e-3
    # resume: same settings and episodes load instead of re-running
    again = run_config("expert", ReferencePlanner(), episodes, EvalConfig(), out_dir=tmp_path, progress=False)
    assert again.paths[0] == js and again.summary == s
    # figures render from the run file
    from hybrid_planner.evaluation import figures

    paths = [figures.accuracy_maps([loaded], tmp_path / "acc.png"),
             figures.smoothness_profiles([loaded, loaded], tmp_path / "smooth.png"),
             figures.joint_smoothness(loaded, tmp_path / "j4.png"),
             figures.collision_heatmap([loaded], tmp_path / "coll.png"),
             figures.log_distance([loaded], tmp_path / "logd.png")]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_replanning_schedule_and_blending(episodes):
    ep = episodes[0]
    pl = RecordingPlanner()
    with Executor(EvalConfig(mesh_check=False)) as ex:
        rec = ex.run_episode(pl, ep)
    # plans at t = 0, 8, 16, 24, 32 of each phase, with rows 0..t observed
    assert [(p, t) for p, t, *_ in pl.seen] == [(p, t) for p in range(3) for t in (0, 8, 16, 24, 32)]
    for p, t, jshape, gshape, hshape in pl.seen:
        assert jshape == (t + 1, 7) and gshape == (t + 1, 61, 4) and hshape == (34, 509)
    ph = rec.phases[1]
    assert [c.step for c in ph.plans] == [0, 8, 16, 24, 32]
    new, old = ph.plans[1].q, ph.plans[0].q
    # thesis 4.2.2: 1/3 new + 2/3 old, then 2/3 new + 1/3 old, then the new plan
    np.testing.assert_allclose(ph.q_cmd[9], new[9] / 3 + 2 * old[9] / 3, atol=1e-12)
    np.testing.assert_allclose(ph.q_cmd[10], 2 * new[10] / 3 + old[10] / 3, atol=1e-12)
    np.testing.assert_allclose(ph.q_cmd[11], new[11], atol=1e-12)
    np.testing.assert_allclose(ph.q_cmd[1:9], old[1:9], atol=1e-12)  # nothing to blend with at t = 0
    # blending off (the ablation): straight to the new plan
    pl2 = RecordingPlanner()
    with Executor(EvalConfig(blend=False, mesh_check=False)) as ex:
        rec2 = ex.run_episode(pl2, ep)
    ph2 = rec2.phases[1]
    np.testing.assert_allclose(ph2.q_cmd[9], ph2.plans[1].q[9], atol=1e-12)


def test_sim_position_control_and_fk_match_pinocchio():
    robot = load_panda()
    cfg = EvalConfig()
    with PandaSim(cfg) as sim:
        assert sim._p.getConnectionInfo(sim.client)["connectionMethod"] == sim._p.DIRECT
        q0 = sim.reset(HOME_Q)
        np.testing.assert_allclose(q0, HOME_Q, atol=1e-12)
        goal = np.array(HOME_Q) + np.array([0.05, -0.04, 0.03, 0.05, -0.05, 0.04, 0.05])
        q1 = sim.step(goal)  # one trajectory step = 20 physics steps of 5 ms
        assert sim.physics_steps == 20
        assert np.abs(q1 - goal).max() < 2e-3
        assert np.abs(q1 - HOME_Q).min() > 0.02  # it moved
        for _ in range(5):
            q1 = sim.step(goal)
        assert np.abs(q1 - goal).max() < 1e-4
        pos, _ = sim.link_pose("panda_grasptarget")
        np.testing.assert_allclose(pos, robot.ee_pose(q1)[:3], atol=1e-6)


def test_ghost_display_spheres_and_rotated_panda(episodes):
    ep = episodes[0]
    with PandaSim(EvalConfig()) as sim:
        sim.set_ghost(ep.ghost_spheres[0, 5], ep.ghost_q[0, 5])
        np.testing.assert_allclose(sim.ghost_sphere_positions(), ep.ghost_spheres[0, 5, :, :3], atol=1e-9)
    robot = load_panda()
    cfg = EvalConfig(ghost_placement="rotate_180")
    assert cfg.resolved_ghost_display == "panda"
    with PandaSim(cfg) as sim:
        q = ep.ghost_q[1, 10]
        sim.set_ghost(None, q)
        expect = apply_placement(robot.ee_pose(q)[:3], "rotate_180", 1.0)
        np.testing.assert_allclose(sim.ghost_panda_link_position(), expect, atol=1e-6)


def test_config_validation():
    with pytest.raises(OutOfRangeError, match="replan_every"):
        EvalConfig(replan_every=0)
    with pytest.raises(OutOfRangeError, match="blend_weights"):
        EvalConfig(blend_weights=(0.5, 1.5))
    with pytest.raises(OutOfRangeError, match="ghost_display"):
        EvalConfig(ghost_display="panda")  # a mirrored Panda cannot stand there
    with pytest.raises(InputError, match="ghost_placement"):
        EvalConfig(ghost_placement="upside_down")
    cfg = EvalConfig()
    assert cfg.plan_steps == (0, 8, 16, 24, 32) and cfg.physics_dt == pytest.approx(0.005)
    assert EvalConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.fingerprint() == EvalConfig(gui=False, realtime=True).fingerprint() != EvalConfig(blend=False).fingerprint()


def test_bad_plan_shape_raises(episodes):
    class Bad:
        def plan(self, obs):
            return SimplePlan(q=np.zeros((10, 7)))

    with Executor(EvalConfig(mesh_check=False)) as ex:
        with pytest.raises(InputError, match="plan.q"):
            ex.run_episode(Bad(), episodes[0])


def test_dataset_episodes_match_the_dataset_ghost():
    from hybrid_planner.evaluation import episodes_from_dataset

    from hybrid_planner.datasets.storage import load_dataset

    ds = load_dataset("collision_avoidance")  # shipped with the package: missing is a failure
    ep = episodes_from_dataset(ds, limit=1)[0]
    p = ds.phase(ep.episode_id, 1)
    np.testing.assert_allclose(ep.ghost_spheres[1], p.ghost_spheres, atol=1e-9)
    np.testing.assert_allclose(ep.reference_q[1], p.q, atol=1e-12)
    np.testing.assert_allclose(ep.targets[1], p.target)


def test_planner_adapter_runs_the_linear_baseline_raw_and_refined(episodes):
    from hybrid_planner.evaluation.planners import make_planner

    ep = episodes[:1]
    raw = run_config("linear", make_planner("linear"), ep, EvalConfig(), progress=False)
    ref = run_config("linear+refine(oracle)", make_planner("linear", refine=True, forecast="oracle"), ep,
                     EvalConfig(), progress=False)
    for res in (raw, ref):
        A = res.arrays
        assert A["plans"].shape == (1, 3, 5, 34, 7) and np.isfinite(A["plans"]).all()
        assert np.isfinite(A["proposals"]).all()  # the planner reports its proposal
        assert set(np.unique(A["plan_certified"])) <= {0, 1}
        assert res.summary["plan_ms_parts"]["total_ms"]["median"] > 0
        # every plan starts from the measured state: rows 0..t are the executed joints
        for ph in range(3):
            for k, t in enumerate(A["plan_steps"]):
                np.testing.assert_allclose(A["plans"][0, ph, k, :t + 1], A["q"][0, ph, :t + 1], atol=1e-6)
    assert ref.refine and ref.forecast == "oracle" and ref.summary["certified_fraction"] is not None
    # knowing the ghost's future, the refined baseline reaches every target within 5 mm
    assert ref.summary["pos_err_cm"]["avg"] < 0.5


def test_unavailable_configurations_say_why():
    from hybrid_planner.evaluation.planners import Unavailable, make_planner

    with pytest.raises(Unavailable, match="not refined"):
        make_planner("expert", refine=True, forecast="static")
    try:
        make_planner("joint-unet")
    except Unavailable as exc:
        assert "checkpoint" in str(exc) or "not installed" in str(exc)


@pytest.mark.parametrize("mode", ["linear", "hold"])
def test_infeasible_jump_lags_at_the_velocity_cap(mode):
    cfg = EvalConfig(command_mode=mode)
    jump = np.array(HOME_Q) + np.array([0.0, 0.0, 0.0, 0.0, 0.6, 0.0, 0.0])  # 6 rad/s asked of joint 5
    with PandaSim(cfg) as sim:
        sim.reset(HOME_Q)
        traj = [sim.step(jump) for _ in range(6)]
    moved = np.abs(traj[0][4] - HOME_Q[4])
    assert moved <= cfg.max_velocities[4] * cfg.dt * 1.05 + 1e-3  # no faster than the datasheet allows
    assert moved > 0.5 * cfg.max_velocities[4] * cfg.dt
    overshoot = max(q[4] for q in traj) - jump[4]
    assert overshoot < 5e-3  # no whip past the target
    assert np.abs(traj[-1] - jump).max() < 1e-3


def test_plans_certified_smooth_are_not_blended_unless_asked(episodes):
    from types import SimpleNamespace

    class Smooth(RecordingPlanner):
        def plan(self, obs):
            res = super().plan(obs)
            return SimpleNamespace(q=res.q, timings={}, certificate=SimpleNamespace(within_limits=True))

    ep = episodes[0]
    for blend_smooth, expect_blend in ((False, False), (True, True)):
        with Executor(EvalConfig(mesh_check=False, blend_smooth=blend_smooth)) as ex:
            rec = ex.run_episode(Smooth(), ep)
        ph = rec.phases[0]
        new, old = ph.plans[1].q, ph.plans[0].q
        want = new[9] / 3 + 2 * old[9] / 3 if expect_blend else new[9]
        np.testing.assert_allclose(ph.q_cmd[9], want, atol=1e-12)
        assert [c.blended for c in ph.plans] == [False] + [expect_blend] * 4


def test_a_planner_error_is_recorded_and_the_arm_keeps_to_the_previous_plan(episodes):
    class FailsAt8(RecordingPlanner):
        def plan(self, obs):
            if obs.t == 8:
                raise InputError("q_executed", "made-up failure")
            return super().plan(obs)

    res = run_config("fails", FailsAt8(), episodes[:1], EvalConfig(mesh_check=False), progress=False)
    A = res.arrays
    assert res.summary["planner_errors"] == 3 and res.summary["plan_statuses"]["error"] == 3
    assert "made-up failure" in res.episodes[0]["errors"][0]
    np.testing.assert_allclose(A["plans"][0, 0, 1, 9:], A["plans"][0, 0, 0, 9:])  # kept the t = 0 plan
    assert A["plan_certified"][0, 0, 1] == 0


def test_observations_are_snapped_onto_a_limit_only_within_the_tolerance():
    from hybrid_planner.robot.limits import DATASHEET_LIMITS as D

    with Executor(EvalConfig(mesh_check=False)) as ex:
        q = np.tile(HOME_Q, (3, 1))
        q[1, 3] = D.q_min[3] - 2e-8  # on the stop, within solver tolerance
        q[2, 3] = D.q_min[3] - 1e-3  # really past the limit: passed on as measured
        seen, n = ex._snap(q)
    assert n == 1 and seen[1, 3] == D.q_min[3] and seen[2, 3] == q[2, 3]


# ---------------------------------------------------------------- substeps (issue 13, item 5)
def test_the_executor_records_the_arm_at_every_substep(episodes):
    ep = episodes[0]
    with Executor(EvalConfig(mesh_check=False)) as ex:
        rec = ex.run_episode(ReferencePlanner(), ep)
    QS = rec.q_sub
    assert QS.shape == (3, 34, 20, 7)
    np.testing.assert_array_equal(QS[:, :, -1], rec.q)  # the last substep is the row
    np.testing.assert_array_equal(QS[0, 0], np.tile(rec.q[0, 0], (20, 1)))  # the start: no step
    # on a smooth plan a substep lies between its step's two rows (to the servo's 0.1 mrad)
    lo = np.minimum(rec.q[:, :-1], rec.q[:, 1:])[:, :, None] - 1e-4
    hi = np.maximum(rec.q[:, :-1], rec.q[:, 1:])[:, :, None] + 1e-4
    assert np.all((QS[:, 1:] >= lo) & (QS[:, 1:] <= hi))
    # a replayed step in a fresh simulator gives the same substeps (PyBullet is deterministic)
    from hybrid_planner.evaluation.sim import PandaSim

    with PandaSim(EvalConfig()) as sim:
        sim.reset(ep.q_start)
        for s in range(1, 4):
            sim.step(rec.phases[0].q_cmd[s])
            np.testing.assert_allclose(sim.last_substeps, QS[0, s], atol=1e-12)


def test_substep_check_of_executed_phases_matches_a_brute_force_check():
    """The linear baseline on a dataset episode where it collides: the bounded mesh check finds the
    same colliding substeps as coal at every substep, and the step-wise collisions are among them."""
    from hybrid_planner.datasets.storage import load_dataset
    from hybrid_planner.evaluation import episodes_from_dataset
    from hybrid_planner.evaluation.metrics import ghost_substeps, mesh_substep_collision
    from hybrid_planner.evaluation.planners import make_planner

    ds = load_dataset("collision_avoidance")
    ep = episodes_from_dataset(ds, indices=[1])
    res = run_config("linear", make_planner("linear"), ep, EvalConfig(), progress=False)
    m = res.episodes[0]
    A = res.arrays
    assert m["mesh"]["pick"]["collides"]  # the case this test is about
    from hybrid_planner.robot.mesh_distance import MeshDistanceChecker

    checker = MeshDistanceChecker(load_panda(), placement="mirror_x", x_offset=1.0, check_limits=False)
    QS, Q, G = A["q_sub"].astype(float)[0], A["q"][0], ep[0].ghost_q
    for ph, key in enumerate(("pick", "place", "retract")):
        gs = ghost_substeps(G[ph], G[ph - 1, -1] if ph else G[0, 0], 20)
        # the run keeps q_sub as float32: recompute both checks from the stored joints
        args = (checker, QS[ph], gs, Q[ph - 1, -1] if ph else Q[0, 0], G[ph - 1, -1] if ph else G[0, 0])
        fast = mesh_substep_collision(*args, start_step=ph > 0)
        brute = mesh_substep_collision(*args, start_step=ph > 0, exhaustive=True)
        assert (fast.collides, fast.first_step, fast.colliding_substeps) == \
               (brute.collides, brute.first_step, brute.colliding_substeps)
        sub = m["mesh_substep"][key]
        assert sub["collides"] == brute.collides and sub["colliding_substeps"] == brute.colliding_substeps
        # every colliding step is a colliding substep (the rows are substeps too)
        assert m["mesh"][key]["colliding_steps"] <= sub["colliding_steps"]
        assert m["sphere"][key]["colliding_steps"] <= m["sphere_substep"][key]["colliding_steps"]
        assert A["mesh_sub_collides"][0, ph] == brute.collides
    s = res.summary
    assert s["collisions_mesh_substep"] >= s["collisions_mesh"] >= 1
    assert s["success_rate_substep"] <= s["success_rate"]
    assert s["substep_checks"]["mesh_exact"] < s["substep_checks"]["points"]


def test_old_run_files_load_with_the_new_columns_none(episodes, tmp_path):
    from hybrid_planner.evaluation.cli import format_row

    res = run_config("expert", ReferencePlanner(), episodes[:1], EvalConfig(), out_dir=tmp_path, progress=False)
    s = res.summary
    assert s["collisions_sphere_substep"] == 0 and s["collisions_mesh_substep"] == 0
    assert s["collision_free"]["substep"] == {"spheres": 1.0, "meshes": 1.0, "both": 1.0}
    assert res.arrays["q_sub"].shape == (1, 3, 34, 20, 7) and res.arrays["mesh_sub_min_dist"].shape == (1, 3, 34)
    assert "substeps: 100.0 % spheres" in format_row(s)
    # make it look like a run file written before the substep check
    js = tmp_path / "expert.json"
    meta = json.loads(js.read_text())
    for k in list(meta["summary"]):
        if "substep" in k or k in ("collision_free", "plan_calls_fallback_stop", "episodes_with_fallback_stop"):
            del meta["summary"][k]
    for e in meta["episodes"]:
        for k in ("sphere_substep", "mesh_substep", "success_substep", "success_mesh_substep", "substep_seconds"):
            del e[k]
    del meta["config"]["substep_check"]
    js.write_text(json.dumps(meta))
    with np.load(tmp_path / "expert.npz") as z:
        kept = {k: z[k] for k in z.files if "_sub" not in k}
    np.savez_compressed(tmp_path / "expert.npz", **kept)
    old = load_run(js)
    assert old.summary["collisions_mesh_substep"] is None and old.summary["success_rate_substep"] is None
    assert old.summary["collision_free"]["per_step"]["meshes"] == 1.0
    assert old.summary["plan_calls_fallback_stop"] == 0
    assert old.episodes[0]["mesh_substep"] is None and "q_sub" not in old.arrays
    assert "substeps: - spheres" in format_row(old.summary)
