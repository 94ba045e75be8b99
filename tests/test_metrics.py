"""Evaluation metrics on hand-made trajectories with known answers."""

import numpy as np
import pytest

from hybrid_planner.evaluation.executor import blend_command
from hybrid_planner.evaluation.metrics import (EpisodeMetrics, PhaseCollision, count_violations, final_pose_errors,
                                               join_phases, max_abs_profiles, mesh_phase_collision,
                                               sphere_phase_collision, step_profiles, summarize,
                                               target_distance_profile)
from hybrid_planner.robot.limits import DATASHEET_LIMITS, PLANNING_LIMITS
from hybrid_planner.robot.pose import pose_from_transform, transform_from_pose
from hybrid_planner.robot import HOME_Q, load_panda

DT = 0.1
T = 34


def _cubic(jerk: float, joint: int = 0, T: int = T, centred: bool = True) -> np.ndarray:
    """q_j(t) = jerk (t - tc)^3 / 6 on one joint (the others at home): constant jerk ``jerk``;
    ``tc`` is the middle of the trajectory (keeps the joint in range)."""
    t = np.arange(T) * DT
    tc = t[-1] / 2 if centred else 0.0
    q = np.tile(HOME_Q, (T, 1))
    q[:, joint] += jerk * (t - tc) ** 3 / 6.0
    return q


def test_constant_jerk_profile_and_violation_counts():
    q = _cubic(600.0, joint=0, T=6)  # joint 1 within +-1.6 rad
    prof = step_profiles(q, DT)
    np.testing.assert_allclose(prof["jerk"][:, 0], 600.0, rtol=1e-7)
    np.testing.assert_allclose(prof["jerk"][:, 1:], 0.0, atol=1e-7)
    t = np.arange(6) * DT - 0.25
    v_exact = 600.0 * (t[1:] ** 3 - t[:-1] ** 3) / 6.0 / DT
    np.testing.assert_allclose(prof["vel"][:, 0], v_exact, rtol=1e-9)
    a_exact = 600.0 * (t[2:] ** 3 - 2 * t[1:-1] ** 3 + t[:-2] ** 3) / 6.0 / DT**2
    np.testing.assert_allclose(prof["acc"][:, 0], a_exact, rtol=1e-9)
    # 3 jerk entries of 600 > 500 (cuRobo) on joint 1; none against the datasheet (7500)
    c = count_violations(q, PLANNING_LIMITS, DT, rest_start=False, rest_end=False)
    assert c["jerk"] == 3 and c["position"] == 0
    assert c["max_ratio_jerk"] == pytest.approx(600.0 / 500.0, rel=1e-7)
    assert count_violations(q, DATASHEET_LIMITS, DT, rest_start=False, rest_end=False)["jerk"] == 0
    assert c["acc"] == int(np.sum(np.abs(a_exact) > 15.0))  # |a| = 60 |t| reaches 15 rad/s^2 only at the ends
    assert c["vel"] == int(np.sum(np.abs(v_exact) > 2.175))
    np.testing.assert_allclose(max_abs_profiles(q, DT)["jerk"], 600.0, rtol=1e-7)


def test_position_violations_are_counted():
    q = np.tile(HOME_Q, (5, 1))
    q[2:4, 3] = -0.01  # joint 4 above its -0.0698 rad limit at two steps
    assert count_violations(q, PLANNING_LIMITS, DT)["position"] == 2


def test_jerk_below_limit_has_no_violation_and_rest_padding_counts_the_stop():
    q = _cubic(100.0, T=8)
    assert count_violations(q, PLANNING_LIMITS, DT, rest_start=False, rest_end=False)["jerk"] == 0
    # stopping dead at the end of a moving trajectory is a huge jerk: rest_end counts it
    c = count_violations(q, PLANNING_LIMITS, DT, rest_start=True, rest_end=True)
    assert c["jerk"] > 0


def test_join_phases_keeps_the_hold_rows():
    Q = np.zeros((3, 34, 7))
    for p in range(3):
        Q[p] = p + np.linspace(0, 1, 34)[:, None]
    J = join_phases(Q)
    assert J.shape == (3 * 34, 7)
    np.testing.assert_array_equal(J[:34], Q[0])
    np.testing.assert_array_equal(J[34:68], Q[1])


# ---------------------------------------------------------------- accuracy
def test_final_pose_error_known_offset():
    robot = load_panda()
    q = np.array(HOME_Q)
    Tee = robot.frame_transforms(q)
    shift = np.eye(4)
    ang = np.radians(10.0)
    shift[:3, :3] = [[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]]
    target_T = Tee @ shift
    target_T[:3, 3] += [0.03, -0.04, 0.0]  # 5 cm
    target = pose_from_transform(target_T)
    pos, angle = final_pose_errors(q[None], target[None], robot)
    assert pos[0] == pytest.approx(0.05, abs=1e-9)
    assert np.degrees(angle[0]) == pytest.approx(10.0, abs=1e-7)
    d, a = target_distance_profile(np.stack([q, q]), target, robot)
    np.testing.assert_allclose(d, 0.05, atol=1e-9)
    # the target's quaternion sign does not matter
    flipped = target.copy()
    flipped[3:] *= -1
    assert final_pose_errors(q[None], flipped[None], robot)[1][0] == pytest.approx(angle[0], abs=1e-9)
    assert np.allclose(transform_from_pose(target)[:3, 3], target_T[:3, 3])


# ---------------------------------------------------------------- collisions
def _two_sphere_phase(touch_steps):
    """Arm: one sphere at the origin, r 0.1. Ghost: one sphere r 0.1 at x = 0.5, moved to x = 0.15
    (overlap 5 cm) at ``touch_steps``."""
    arm = np.zeros((T, 1, 4))
    arm[..., 3] = 0.1
    ghost = np.zeros((T, 1, 4))
    ghost[..., 0], ghost[..., 3] = 0.5, 0.1
    ghost[list(touch_steps), 0, 0] = 0.15
    return arm, ghost


def test_sphere_collision_at_one_step_counts_once():
    arm, ghost = _two_sphere_phase([17])
    c = sphere_phase_collision(arm, ghost)
    assert c.collides and c.first_step == 17 and c.colliding_steps == 1
    assert c.min_distance[17] == pytest.approx(-0.05)
    assert c.min_distance[0] == pytest.approx(0.3)
    arm, ghost = _two_sphere_phase(range(5, 12))
    c = sphere_phase_collision(arm, ghost)
    assert c.collides and c.first_step == 5 and c.colliding_steps == 7
    arm, ghost = _two_sphere_phase([])
    c = sphere_phase_collision(arm, ghost)
    assert not c.collides and c.first_step == -1
    # a margin turns clearance below it into a collision
    assert sphere_phase_collision(arm, ghost, margin=0.35).collides


def test_mesh_collision_at_one_step_and_spheres_agree():
    from hybrid_planner.robot.mesh_distance import MeshDistanceChecker
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions
    from hybrid_planner.robot.mesh_distance import apply_placement_spheres

    robot = load_panda()
    # the ghost stands 0.8 m away at home; at step 3 the arm reaches forward into it
    reach = np.array(HOME_Q) + np.array([0.0, 1.0, 0.0, 1.3, 0.0, -0.3, 0.0])
    q = np.tile(HOME_Q, (6, 1))
    q[3] = reach
    gq = np.tile(HOME_Q, (6, 1))
    checker = MeshDistanceChecker(robot, placement="mirror_x", x_offset=0.8)
    c = mesh_phase_collision(checker, q, gq)
    assert c.collides and c.first_step == 3 and c.colliding_steps == 1
    assert c.min_distance[0] > 0.05 and c.min_distance[3] <= 0.0
    sm = load_sphere_model("panda")
    own = sphere_positions(robot, sm, q)
    ghost = apply_placement_spheres(sphere_positions(robot, sm, gq), "mirror_x", 0.8)
    s = sphere_phase_collision(own, ghost)
    assert s.collides and s.first_step == 3  # the spheres cover the meshes: they collide where the meshes do


# ---------------------------------------------------------------- aggregation
def _ep(i, pos, ang, sph, mesh, jerk=0, plan=(1.0, 2.0)):
    pc = lambda b: PhaseCollision(bool(b), 3 if b else -1, np.full(T, -0.01 if b else 0.1), int(b))
    v = {"vel": 0, "acc": 0, "jerk": jerk, "position": 0, "max_ratio_vel": 0.1, "max_ratio_acc": 0.1,
         "max_ratio_jerk": 1.2 if jerk else 0.5}
    return EpisodeMetrics(i, np.array(pos), np.array(ang), [pc(b) for b in sph], [pc(b) for b in mesh],
                          {"curobo": v, "datasheet": dict(v, jerk=0)}, list(plan), [True, True])


def test_summarize_known_rows():
    ms = [_ep(0, [0.01, 0.02, 0.0], [0.1, 0.0, 0.0], [1, 1, 0], [1, 0, 0], jerk=3),
          _ep(1, [0.03, 0.00, 0.0], [0.0, 0.0, 0.0], [0, 0, 0], [0, 0, 1]),
          _ep(2, [0.02, 0.04, 0.0], [0.0, 0.2, 0.0], [0, 0, 0], [0, 0, 0], plan=(3.0, 100.0))]
    row = summarize(ms)
    assert row["episodes"] == 3
    assert row["success_rate"] == pytest.approx(2 / 3)  # episode 0 collided (twice: still one failed episode)
    assert row["success_rate_mesh"] == pytest.approx(1 / 3)
    assert row["success_rate_both"] == pytest.approx(1 / 3)
    assert row["collisions_sphere"] == 2 and row["collisions_mesh"] == 2
    assert row["collisions_sphere_by_phase"] == {"pick": 1, "place": 1, "retract": 0}
    assert row["pos_err_cm"]["pick"] == pytest.approx(2.0)
    assert row["pos_err_cm"]["place"] == pytest.approx(2.0)
    assert row["pos_err_cm"]["avg"] == pytest.approx(4.0 / 3.0)
    assert row["ang_err_deg"]["pick"] == pytest.approx(np.degrees(0.1) / 3)
    assert row["limit_violations"] == {"vel": 0, "acc": 0, "jerk": 3}
    assert row["limit_violations_datasheet"]["jerk"] == 0
    assert row["episodes_with_jerk_violation"] == 1
    assert row["plan_ms"]["median"] == pytest.approx(2.0)  # of 1, 1, 2, 2, 3, 100
    assert row["plan_ms"]["p95"] == pytest.approx(np.percentile([1, 2, 1, 2, 3, 100], 95))
    assert row["certified_fraction"] == 1.0


# ---------------------------------------------------------------- blending
def test_blend_weights_thesis():
    new, old = np.full(7, 3.0), np.zeros(7)
    w = (1 / 3, 2 / 3)
    np.testing.assert_allclose(blend_command(new, old, 1, w), 1.0)  # 1/3 new + 2/3 old
    np.testing.assert_allclose(blend_command(new, old, 2, w), 2.0)  # 2/3 new + 1/3 old
    np.testing.assert_allclose(blend_command(new, old, 3, w), 3.0)
    np.testing.assert_allclose(blend_command(new, None, 1, w), 3.0)


def test_violations_across_a_phase_handover_are_located():
    from hybrid_planner.evaluation.metrics import violation_entries

    # phase 0 ends arriving at 1 rad/s on joint 1; phase 1 leaves backwards at 1 rad/s. Each phase
    # alone, padded with rest, decelerates / accelerates at 10 rad/s^2 (< 15); so does the joined
    # episode when the arm holds still for the handover step (its row 0 is the last configuration).
    q0 = np.tile(HOME_Q, (34, 1))
    q0[-1, 0] += 0.1
    q1 = np.tile(q0[-1], (34, 1))
    q1[1:, 0] -= 0.1
    for q in (q0, q1):
        assert count_violations(q, PLANNING_LIMITS, DT)["acc"] == 0
    rest = np.tile(q1[-1], (34, 1))
    c = count_violations(join_phases(np.stack([q0, q1, rest])), PLANNING_LIMITS, DT, boundaries=(34, 68))
    assert c["acc"] == 0 and c["boundary_acc"] == 0
    # an arm that kept moving through the handover step (row 0 of phase 1 one more step along),
    # then turns back: each phase alone is still within the limits, joined the turn takes 20 rad/s^2
    q1b = q1 + np.r_[0.1, np.zeros(6)]
    q1b[1:, 0] = q0[-1, 0]
    assert count_violations(q1b, PLANNING_LIMITS, DT)["acc"] == 0
    J = join_phases(np.stack([q0, q1b, np.tile(q1b[-1], (34, 1))]))
    c = count_violations(J, PLANNING_LIMITS, DT, boundaries=(34, 68))
    assert c["acc"] == 1 and c["boundary_acc"] == 1
    (kind, lo, hi, joint, value), = [e for e in violation_entries(J, PLANNING_LIMITS, DT) if e[0] == "acc"]
    assert (lo, hi, joint) == (33, 35, 0) and value == pytest.approx(-20.0)


# ---------------------------------------------------------------- substep collisions
S = 20


def _checker(x_offset=0.8):
    from hybrid_planner.robot.mesh_distance import MeshDistanceChecker

    return MeshDistanceChecker(load_panda(), placement="mirror_x", x_offset=x_offset, check_limits=False)


def _sphere_arrays(q_sub, ghost_sub, x_offset=0.8):
    """World spheres of the arm (T, S, N, 4) and of the placed ghost (T, S, M, 4) at every substep."""
    from hybrid_planner.robot.mesh_distance import apply_placement_spheres
    from hybrid_planner.robot.spheres import load_sphere_model
    from hybrid_planner.robot.sphere_kinematics import sphere_positions

    robot, sm = load_panda(), load_sphere_model("panda")
    shape = q_sub.shape[:2]
    own = sphere_positions(robot, sm, q_sub.reshape(-1, 7), check_limits=False)
    gs = apply_placement_spheres(sphere_positions(robot, sm, ghost_sub.reshape(-1, 7), check_limits=False),
                                 "mirror_x", x_offset)
    return own.reshape(shape + own.shape[1:]), gs.reshape(shape + gs.shape[1:])


def test_link_reach_bounds_how_far_every_mesh_vertex_moves():
    from hybrid_planner.evaluation.metrics import link_reach
    from hybrid_planner.robot.limits import DATASHEET_LIMITS as D
    from hybrid_planner.robot.meshes import link_collision_meshes

    robot = load_panda()
    reach = link_reach(robot)
    meshes = link_collision_meshes(robot)
    assert reach.names == tuple(meshes) and reach.radius.shape == (len(meshes), 7)
    assert np.all(reach.radius[reach.names.index("panda_link0")] == 0)  # the base does not move
    assert np.all(reach.radius[reach.names.index("panda_link3"), 3:] == 0)  # joints after link 3 do not move it
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(40):
        q = rng.uniform(D.q_min, D.q_max)
        dq = rng.normal(size=7) * rng.uniform(0.001, 0.4)
        q2 = np.clip(q + dq, D.q_min, D.q_max)
        for li, name in enumerate(reach.names):
            V = np.asarray(meshes[name].vertices)
            moved = np.linalg.norm(robot.points_world(q2, name, V) - robot.points_world(q, name, V), axis=-1).max()
            bound = float(np.abs(q2 - q) @ reach.radius[li])
            assert moved <= bound + 1e-9, (name, moved, bound)
            if bound > 1e-3:
                worst = max(worst, moved / bound)
        # the robot-wide displacement is the largest link bound
        assert reach.displacement(q2 - q) == pytest.approx(float((np.abs(q2 - q) @ reach.radius.T).max()))
    assert worst > 0.5  # and it is not uselessly loose: some vertex moves at least half of it


def test_mesh_distance_lower_bound_is_sound_against_exact_distances():
    from hybrid_planner.evaluation.metrics import link_reach, mesh_distance_lower_bound

    checker = _checker()
    reach = link_reach(checker.robot, checker.links_a.names)
    rng = np.random.default_rng(4)
    home = np.array(HOME_Q)
    for _ in range(30):
        qa0 = home + rng.normal(size=7) * 0.3
        qb0 = home + rng.normal(size=7) * 0.3
        qa = qa0 + rng.normal(size=(5, 7)) * 0.05
        qb = qb0 + rng.normal(size=(5, 7)) * 0.05
        d0 = checker.distance_to_robot(qa0, qb0).distance
        lb = mesh_distance_lower_bound([d0], qa0[None], qb0[None], qa, qb, reach, reach)
        exact = checker.phase_min_distances(qa, qb)
        assert np.all(lb <= exact + 1e-9)


def _arm_excursion_phase():
    """The arm stands at home at every row; during the step that ends at row 12 it reaches forward
    into the ghost (0.8 m away, at home) and back. Distances at the rows: 9.8 cm."""
    home = np.array(HOME_Q)
    reach = home + np.array([0.0, 1.0, 0.0, 1.3, 0.0, -0.3, 0.0])
    q_sub = np.tile(home, (T, S, 1))
    f = np.sin(np.pi * np.arange(1, S + 1) / S)  # 0 at both ends of the step, 1 in the middle
    q_sub[12] = home + 0.5 * f[:, None] * (reach - home)
    ghost_sub = np.tile(home, (T, S, 1))
    return q_sub, ghost_sub


def _ghost_sweep_phase():
    """The arm stands 70 % of the way to the forward reach; between rows 19 and 20 the ghost's first
    joint turns from -1 to +1 rad through the arm (clear at both rows, in contact half-way)."""
    from hybrid_planner.evaluation.metrics import ghost_substeps

    home = np.array(HOME_Q)
    arm = home + 0.7 * np.array([0.0, 1.0, 0.0, 1.3, 0.0, -0.3, 0.0])
    g = np.tile(home, (T, 1))
    g[:20, 0] -= 1.0
    g[20:, 0] += 1.0
    return np.tile(arm, (T, S, 1)), ghost_substeps(g, g[0], S), g


def test_a_contact_between_two_steps_is_caught_at_the_substeps_and_missed_at_the_steps():
    from hybrid_planner.evaluation.metrics import mesh_substep_collision, sphere_substep_collision

    checker = _checker()
    for case in ("arm", "ghost"):
        if case == "arm":
            q_sub, ghost_sub = _arm_excursion_phase()
            ghost_rows = ghost_sub[:, -1]
            want_row = 12
        else:
            q_sub, ghost_sub, ghost_rows = _ghost_sweep_phase()
            want_row = 20
        q_rows = q_sub[:, -1]
        step = mesh_phase_collision(checker, q_rows, ghost_rows)
        assert not step.collides and step.min_distance.min() > 0.02  # the step-wise check sees nothing
        own, gs = _sphere_arrays(q_sub, ghost_sub)
        assert not sphere_phase_collision(own[:, -1], gs[:, -1]).collides
        mesh = mesh_substep_collision(checker, q_sub, ghost_sub, q_rows[0], ghost_rows[0], start_step=False,
                                      d_rows=step.min_distance)
        sph = sphere_substep_collision(own, gs, start_step=False)
        brute = mesh_substep_collision(checker, q_sub, ghost_sub, q_rows[0], ghost_rows[0], start_step=False,
                                       exhaustive=True)
        for c in (mesh, sph, brute):
            assert c.collides and c.first_step == want_row and c.colliding_steps == 1, (case, c)
            assert want_row - 1 < c.first_time < want_row
            assert c.points == 1 + (T - 1) * S
        # the exact distances inside the step: independent coal queries at every substep of that step
        exact = checker.phase_min_distances(q_sub[want_row], ghost_sub[want_row])
        assert exact.min() < -0.005
        assert mesh.colliding_substeps == brute.colliding_substeps == int(np.sum(exact <= 0.0))
        k_first = int(np.argmax(exact <= 0.0))
        assert mesh.first_time == pytest.approx(want_row - 1 + (k_first + 1) / S)
        assert mesh.min_distance[want_row] == pytest.approx(exact.min(), abs=1e-12)
        # the bound spares the far steps: only the conflicted step is computed substep by substep
        assert mesh.exact_checks <= S - 1 and brute.exact_checks == brute.points


def test_bounded_substep_mesh_check_agrees_with_the_brute_force_check():
    from hybrid_planner.evaluation.metrics import ghost_substeps, mesh_substep_collision

    checker = _checker(0.8)
    rng = np.random.default_rng(5)
    home = np.array(HOME_Q)
    reach = np.array([0.0, 1.0, 0.0, 1.3, 0.0, -0.3, 0.0])
    for trial in range(2):
        # a phase that approaches the ghost and retreats, with jittery substeps; the ghost waves its first joints
        f = np.clip(np.sin(np.linspace(0, np.pi, T * S)) * rng.uniform(0.4, 0.8), 0, 1)
        q_sub = (home + f[:, None] * reach + rng.normal(size=(T * S, 7)) * 0.004).reshape(T, S, 7)
        g = np.tile(home, (T, 1))
        g[:, 0] += 0.6 * np.sin(np.linspace(0, 3 * np.pi, T) + trial)
        g[:, 1] += 0.2 * np.cos(np.linspace(0, 2 * np.pi, T))
        g_prev = home.copy()
        ghost_sub = ghost_substeps(g, g_prev, S)
        q_prev = home.copy()
        for margin in (0.0, 0.03):
            fast = mesh_substep_collision(checker, q_sub, ghost_sub, q_prev, g_prev, margin)
            brute = mesh_substep_collision(checker, q_sub, ghost_sub, q_prev, g_prev, margin, exhaustive=True)
            assert brute.collides  # the test phases do reach the ghost
            for k in ("collides", "first_step", "colliding_steps", "colliding_substeps", "points"):
                assert getattr(fast, k) == getattr(brute, k), (trial, margin, k)
            assert fast.first_time == pytest.approx(brute.first_time)
            thr = max(margin, 0.0)
            low = brute.min_distance <= thr
            np.testing.assert_allclose(fast.min_distance[low], brute.min_distance[low], atol=1e-12)
            assert np.all(fast.min_distance[~low] > thr)
            assert fast.exact_checks < brute.exact_checks  # the bound saved work


def test_ghost_substeps_interpolate_linearly_between_rows():
    from hybrid_planner.evaluation.metrics import ghost_substeps

    g = np.tile(HOME_Q, (3, 1))
    g[1, 0] += 0.2
    g[2, 0] += 0.4
    start = np.array(HOME_Q) - np.r_[0.2, np.zeros(6)]
    out = ghost_substeps(g, start, 4)
    assert out.shape == (3, 4, 7)
    np.testing.assert_allclose(out[:, -1], g)
    np.testing.assert_allclose(out[0, :, 0], HOME_Q[0] - 0.2 + 0.2 * np.arange(1, 5) / 4)
    np.testing.assert_allclose(out[2, 1, 0], HOME_Q[0] + 0.3)
    np.testing.assert_allclose(out[..., 1:], np.broadcast_to(np.array(HOME_Q)[1:], (3, 4, 6)))


def _sub(b):
    from hybrid_planner.evaluation.metrics import SubstepCollision

    return SubstepCollision(bool(b), 3 if b else -1, np.full(T, -0.01 if b else 0.1), int(b),
                            2.5 if b else float("nan"), 4 * int(b), 680, 3)


def test_summarize_substep_columns_and_fallback_stops():
    ms = [_ep(0, [0.01, 0.0, 0.0], [0.0] * 3, [0, 0, 0], [0, 0, 0]),
          _ep(1, [0.01, 0.0, 0.0], [0.0] * 3, [0, 0, 0], [0, 0, 0]),
          _ep(2, [0.01, 0.0, 0.0], [0.0] * 3, [1, 0, 0], [0, 0, 0])]
    # episode 0 collides between two steps (spheres and meshes), episode 2 at a step
    subs = ([1, 0, 0], [1, 1, 0]), ([0, 0, 0], [0, 0, 0]), ([1, 0, 0], [0, 0, 0])
    for m, (s_, m_) in zip(ms, subs):
        m.sphere_sub, m.mesh_sub = [_sub(b) for b in s_], [_sub(b) for b in m_]
        m.statuses = ["ok", "fallback_stop", "ok"] if m.episode_id == 1 else ["ok", "ok", "repaired"]
    row = summarize(ms)
    assert row["success_rate"] == pytest.approx(2 / 3) and row["success_rate_mesh"] == 1.0
    assert row["success_rate_substep"] == pytest.approx(1 / 3)
    assert row["success_rate_mesh_substep"] == pytest.approx(2 / 3)
    assert row["success_rate_both_substep"] == pytest.approx(1 / 3)
    assert row["collisions_sphere_substep"] == 2 and row["collisions_mesh_substep"] == 2
    assert row["collisions_mesh_substep_by_phase"] == {"pick": 1, "place": 1, "retract": 0}
    assert row["collision_free"] == {"per_step": {"spheres": pytest.approx(2 / 3), "meshes": 1.0, "both": pytest.approx(2 / 3)},
                                     "substep": {"spheres": pytest.approx(1 / 3), "meshes": pytest.approx(2 / 3),
                                                 "both": pytest.approx(1 / 3)}}
    assert row["substep_checks"]["points"] == 9 * 680 and row["substep_checks"]["mesh_exact"] == 27
    assert row["plan_statuses"] == {"fallback_stop": 1, "ok": 6, "repaired": 2}
    assert row["plan_calls_fallback_stop"] == 1 and row["episodes_with_fallback_stop"] == 1
    # without substep metrics (an old run): the substep columns are None, the per-step ones unchanged
    for m in ms:
        m.sphere_sub = m.mesh_sub = None
    old = summarize(ms)
    assert old["success_rate_substep"] is None and old["collisions_mesh_substep"] is None
    assert old["collision_free"]["substep"] == {"spheres": None, "meshes": None, "both": None}
    assert old["success_rate"] == row["success_rate"]


def test_upgrade_summary_fills_missing_columns_with_none():
    from hybrid_planner.evaluation.metrics import SUBSTEP_SUMMARY_KEYS, upgrade_summary

    old = {"success_rate": 0.5, "success_rate_mesh": 0.75, "success_rate_both": 0.5, "plan_statuses": {"ok": 3}}
    new = upgrade_summary(old)
    assert new["plan_calls_fallback_stop"] == 0  # derivable from the statuses it has
    assert all(new[k] is None for k in SUBSTEP_SUMMARY_KEYS if k != "plan_calls_fallback_stop")
    assert new["collision_free"]["per_step"] == {"spheres": 0.5, "meshes": 0.75, "both": 0.5}
    assert new["collision_free"]["substep"]["meshes"] is None
    assert "collision_free" not in old  # the input is not modified


def test_link_reach_rejects_a_joint_it_cannot_bound_with_a_typed_error():
    """(was a NameError: the module raised InputError without importing it)"""
    from hybrid_planner.errors import InputError
    from hybrid_planner.evaluation.metrics import _joint_axis

    class Prismatic:
        def shortname(self):
            return "JointModelPX"

    with pytest.raises(InputError, match="robot"):
        _joint_axis(Prismatic())
