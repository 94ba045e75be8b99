"""QP refinement: outputs checked numerically without the solver, failures reported, linearisation vs
finite differences, determinism, typed errors."""

import numpy as np
import pytest

from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.errors import InputError, NonFiniteError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.robot.limits import DT, PLANNING_LIMITS
from hybrid_planner.robot.pose import pose_error
from hybrid_planner.refine import RefineConfig, build_refinement_qp, certify, get_refiner, refine
from hybrid_planner.refinement.crafted import crafted_problem, min_jerk
from hybrid_planner.refinement.qp import target_residual
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.smoothness import check_limits, finite_differences
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


@pytest.fixture(scope="module")
def problems():
    return [crafted_problem(s) for s in (0, 1, 2)]


def dense_clearance(q, obstacles, start_step, per_step=64):
    """Least clearance along the joint-linear path from ``start_step`` on, densely, plus at the steps."""
    T = q.shape[0]
    ts = np.linspace(start_step, T - 1, (T - 1 - start_step) * per_step + 1)
    a = np.minimum(np.floor(ts).astype(int), T - 2)
    w = (ts - a)[:, None]
    Q = (1 - w) * q[a] + w * q[a + 1]
    O = (1 - w[..., None]) * obstacles[a] + w[..., None] * obstacles[a + 1]
    dense = signed_distances(sphere_positions(ROBOT, SPHERES, Q, check_limits=False), O).min()
    steps = signed_distances(sphere_positions(ROBOT, SPHERES, q[start_step:], check_limits=False),
                             obstacles[start_step:]).min()
    return float(dense), float(steps)


def assert_meets_constraints(res, prob, cfg, n_fixed=1, q_executed=None):
    """Every constraint, checked from the trajectory alone."""
    q = res.q
    assert q.shape == prob.proposal.shape
    if q_executed is None:
        np.testing.assert_array_equal(q[0], prob.proposal[0])
    else:
        np.testing.assert_array_equal(q[:n_fixed], q_executed)
    # limits, by finite differences (rest at both ends of the phase)
    lim = cfg.limits
    v, a, j = finite_differences(q, DT, rest_start=True, rest_end=True)
    window = slice(max(0, n_fixed - 3), None)
    assert np.all(q >= lim.q_min) and np.all(q <= lim.q_max)
    assert np.all(np.abs(v[window]) <= lim.v_max * (1 + 1e-6))
    assert np.all(np.abs(a[window]) <= lim.a_max * (1 + 1e-6))
    assert np.all(np.abs(j[window]) <= lim.j_max * (1 + 1e-6))
    # clearance: margin at every step, and (densely) nowhere closer than the proven path margin
    dense, steps = dense_clearance(q, prob.obstacles, n_fixed - 1)
    assert steps >= cfg.margin_m - 1e-9
    assert dense >= cfg.path_margin_m - 1e-9
    assert res.path_clearance_lb_m <= dense + 1e-9  # the proven bound is a lower bound
    # target
    pe, ae = pose_error(ROBOT.ee_pose(q[-1]), prob.target_pose)
    assert pe <= cfg.target_tol_pos_m and ae <= cfg.target_tol_ang_rad
    assert res.target_pos_err_m == pytest.approx(float(pe), abs=1e-9)


@pytest.mark.parametrize("solver", ["osqp", "piqp"])
def test_colliding_proposals_are_made_safe(problems, solver):
    cfg = RefineConfig(solver=solver)
    for prob in problems:
        before = certify(prob.proposal, prob.obstacles, target_pose=prob.target_pose, config=cfg)
        assert not before.collision_free and before.min_clearance_m < 0  # the proposal collides
        res = refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose, config=cfg)
        assert res.status == "certified", res.message
        assert res.certified and res.collision_free and res.within_limits and res.target_reached
        assert not res.proposal_certified and res.iterations >= 1
        assert len(res.solve_times_s) == res.iterations
        assert_meets_constraints(res, prob, cfg)
        # the flags agree with an independent certificate of the returned trajectory
        again = certify(res.q, prob.obstacles, target_pose=prob.target_pose, config=cfg)
        assert again.certified and again.min_clearance_m == pytest.approx(res.min_clearance_m)


def test_joint_goal_mode(problems):
    prob = problems[0]
    res = refine(prob.proposal, prob.obstacles, goal_q=prob.goal_q)
    assert res.certified, res.message
    np.testing.assert_allclose(res.q[-1], prob.goal_q, atol=1e-6)
    dense, steps = dense_clearance(res.q, prob.obstacles, 0)
    assert steps >= RefineConfig().margin_m - 1e-9 and dense > 0


def test_replanning_mid_phase_keeps_the_executed_prefix(problems):
    prob = problems[1]
    cfg = RefineConfig()
    n = 8
    executed = prob.proposal[:n]  # executed so far: the (still clear) first steps of the proposal
    res = refine(prob.proposal, prob.obstacles, q_executed=executed, target_pose=prob.target_pose, config=cfg)
    assert res.certified, res.message
    assert res.n_fixed == n
    assert_meets_constraints(res, prob, cfg, n_fixed=n, q_executed=executed)


def test_certified_proposal_is_returned_unchanged(problems):
    prob = problems[0]
    far = prob.obstacles.copy()
    far[..., 0] += 5.0  # the ghost far away
    res = refine(prob.proposal, far, target_pose=prob.target_pose)
    assert res.certified and res.iterations == 0 and res.proposal_certified
    np.testing.assert_array_equal(res.q, prob.proposal)


def test_infeasible_problem_is_reported_failed(problems):
    prob = problems[0]
    # three steps left to move joint 1 by 2 rad: impossible within the velocity/jerk limits
    goal = prob.proposal[-1].copy()
    goal[0] = np.clip(goal[0] + 2.0, PLANNING_LIMITS.q_min[0], PLANNING_LIMITS.q_max[0])
    res = refine(prob.proposal, prob.obstacles, q_executed=prob.proposal[:31], goal_q=goal)
    assert res.status == "infeasible" and not res.certified
    assert "infeasible" in res.message
    assert res.q.shape == prob.proposal.shape and np.all(np.isfinite(res.q))


def test_unresolvable_collision_is_never_marked_safe(problems):
    prob = problems[0]
    # an obstacle swallowing the target: the goal cannot be reached collision-free
    tgt = np.broadcast_to(np.r_[prob.target_pose[:3], 0.15], (prob.proposal.shape[0], 1, 4))
    obstacles = np.concatenate([prob.obstacles, tgt], axis=1)
    res = refine(prob.proposal, obstacles, target_pose=prob.target_pose, config=RefineConfig(max_iterations=4))
    assert not res.certified
    assert res.status in ("uncertified_collision", "uncertified_target")
    cert = certify(res.q, obstacles, target_pose=prob.target_pose)
    assert cert.certified is False
    if res.status == "uncertified_collision":
        assert not res.collision_free and "clearance" in res.message


def test_certify_detects_collision_between_steps():
    """Two steps clear of a thin obstacle, the straight path between them through it: not certified."""
    q = min_jerk(HOME_Q, HOME_Q + np.array([1.2, 0, 0, 0, 0, 0, 0]), 34)
    P = sphere_positions(ROBOT, SPHERES, q)
    # a small sphere on the hand's path between steps 16 and 17 (not at either step)
    hand = SPHERES.indices_of("panda_hand")[0]
    mid = 0.5 * (P[16, hand, :3] + P[17, hand, :3])
    obs = np.broadcast_to(np.r_[mid, 0.002], (34, 1, 4)).copy()
    steps_clear = signed_distances(P, obs).min()
    cert = certify(q, obs, config=RefineConfig(margin_m=0.0, sample_spacing_m=0.005))
    assert not cert.collision_free
    assert cert.min_clearance_m < min(steps_clear, 0.0)


def test_linearization_matches_finite_differences(problems):
    prob = problems[2]
    rq = build_refinement_qp(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    lin = rq.linearization
    assert lin.interval.size > 0
    A = rq.qp.A.tocsr()
    x = rq.iterate
    n_fixed = rq.n_fixed
    rng = np.random.default_rng(0)
    eps = 1e-6
    for r in rng.choice(lin.interval.size, size=min(8, lin.interval.size), replace=False):
        k, slot, alpha = int(lin.interval[r]), int(lin.slot[r]), float(lin.alpha[r])
        i, j = int(lin.robot[r]), int(lin.obstacle[r])
        a = n_fixed - 1 + k
        row = A[rq.collision_row(k, slot)].toarray().ravel()

        def clearance(qa, qb):
            qs = (1 - alpha) * qa + alpha * qb
            c = sphere_positions(ROBOT, SPHERES, qs, check_limits=False)[i]
            o = (1 - alpha) * prob.obstacles[a, j] + alpha * prob.obstacles[a + 1, j]
            return np.linalg.norm(c[:3] - o[:3]) - c[3] - o[3]

        d0 = clearance(x[a], x[a + 1])
        assert d0 == pytest.approx(lin.clearance[r], abs=1e-12)
        fd_b = np.array([(clearance(x[a], x[a + 1] + eps * e) - clearance(x[a], x[a + 1] - eps * e)) / (2 * eps)
                         for e in np.eye(7)])
        cols_b = slice((a + 1 - n_fixed) * 7, (a + 2 - n_fixed) * 7)
        np.testing.assert_allclose(row[cols_b], fd_b, atol=1e-6)
        if a >= n_fixed:
            fd_a = np.array([(clearance(x[a] + eps * e, x[a + 1]) - clearance(x[a] - eps * e, x[a + 1])) / (2 * eps)
                             for e in np.eye(7)])
            np.testing.assert_allclose(row[(a - n_fixed) * 7:(a + 1 - n_fixed) * 7], fd_a, atol=1e-6)
        # the row's slack coefficient and bound: row.x + s >= m - d + row.x_k
        assert row[rq.variables["collision_slack"]][k * rq.K + slot] == 1.0
    # target rows: r(q + dq) = r(q) - G dq + O(dq^2)
    qT = x[-1]
    r0, G = target_residual(ROBOT, qT, prob.target_pose)
    np.testing.assert_allclose(A[rq.rows["target"]].toarray()[:, rq.variables["q"]][:, -7:], G)
    for e in np.eye(7):
        rp, _ = target_residual(ROBOT, qT + eps * e, prob.target_pose)
        rm, _ = target_residual(ROBOT, qT - eps * e, prob.target_pose)
        np.testing.assert_allclose((rp - rm) / (2 * eps), -G @ e, atol=1e-6)


def test_qp_pattern_is_fixed_and_inputs_untouched(problems):
    prob = problems[0]
    cfg = RefineConfig(pairs_per_interval=5)
    ref = get_refiner(cfg)
    prop = prob.proposal.copy()
    obs = prob.obstacles.copy()
    r1 = ref.refine(prop, obs, target_pose=prob.target_pose)
    r2 = ref.refine(problems[1].proposal, problems[1].obstacles, target_pose=problems[1].target_pose)
    np.testing.assert_array_equal(prop, prob.proposal)
    np.testing.assert_array_equal(obs, prob.obstacles)
    (ws,) = [w for k, w in ref._workspaces.items() if k == (34, 1, "pose")]
    assert ws["backend"].n_setups == 1  # every solve of both calls reused one OSQP setup
    assert r1.iterations + r2.iterations >= 2
    q1 = build_refinement_qp(prob.proposal, prob.obstacles, target_pose=prob.target_pose, config=cfg).qp
    q2 = build_refinement_qp(problems[1].proposal, problems[1].obstacles, target_pose=problems[1].target_pose,
                             config=cfg).qp
    np.testing.assert_array_equal(q1.A.indices, q2.A.indices)
    np.testing.assert_array_equal(q1.A.indptr, q2.A.indptr)
    assert np.all(q1.l <= q1.u)


def test_same_input_same_output(problems):
    prob = problems[0]
    a = refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    refine(problems[2].proposal, problems[2].obstacles, target_pose=problems[2].target_pose)  # disturb state
    b = refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.status == b.status and a.iterations == b.iterations


def test_bad_input_raises_typed_errors(problems):
    prob = problems[0]
    with pytest.raises(ShapeError, match="proposal"):
        refine(prob.proposal[:, :6], prob.obstacles)
    with pytest.raises(ShapeError, match="obstacles"):
        refine(prob.proposal, prob.obstacles[:10])
    bad = prob.proposal.copy()
    bad[3, 2] = np.nan
    with pytest.raises(NonFiniteError, match="proposal"):
        refine(bad, prob.obstacles)
    out = prob.proposal.copy()
    out[5, 0] = 3.5
    with pytest.raises(OutOfRangeError, match="proposal"):
        refine(out, prob.obstacles)
    with pytest.raises(OutOfRangeError, match="q_executed"):
        refine(prob.proposal, prob.obstacles, q_executed=np.full((2, 7), 5.0))
    with pytest.raises(ShapeError, match="q_executed"):
        refine(prob.proposal, prob.obstacles, q_executed=prob.proposal)  # nothing left to plan
    neg = prob.obstacles.copy()
    neg[0, 0, 3] = -0.1
    with pytest.raises(OutOfRangeError, match="obstacles"):
        refine(prob.proposal, neg)
    with pytest.raises(InputError, match="target_pose"):
        refine(prob.proposal, prob.obstacles, target_pose=np.r_[0.5, 0, 0.3, 2.0, 0, 0, 0])
    with pytest.raises(UnknownNameError, match="'osqp'"):
        RefineConfig(solver="gurobi")
    with pytest.raises(OutOfRangeError, match="margin_m"):
        RefineConfig(margin_m=-0.01)
    with pytest.raises(OutOfRangeError, match="config"):
        refine(prob.proposal, prob.obstacles, config={"margin_m": 0.02})
    with pytest.raises(OutOfRangeError, match="limits"):
        RefineConfig(limits=PLANNING_LIMITS.scaled(10.0))


def test_inspected_qp_solves_the_same_with_any_backend(problems):
    from hybrid_planner.solvers import make_backend

    prob = problems[1]
    rq = build_refinement_qp(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    sols = {}
    for name in ("osqp", "piqp"):
        b = make_backend(name, tolerance=1e-7)
        b.setup(rq.qp)
        sol = b.solve()
        assert sol.ok
        sols[name] = rq.trajectory(sol.x)
        Ax = rq.qp.A @ sol.x
        assert np.all(Ax >= rq.qp.l - 1e-5) and np.all(Ax <= np.minimum(rq.qp.u, 1e20) + 1e-5)
    np.testing.assert_allclose(sols["osqp"], sols["piqp"], atol=1e-3)
    np.testing.assert_array_equal(sols["piqp"][0], prob.proposal[0])
    # the trust box holds
    assert np.max(np.abs(sols["piqp"] - rq.iterate)) <= rq.trust_region_rad + 1e-6


def test_blocked_end_is_repaired_with_collision_aware_ik():
    """An obstacle on the elbow of the proposal's final configuration: the pose target is reachable on
    another IK branch, which only the terminal IK finds (local SCP alone cannot switch branches)."""
    prob = crafted_problem(0)
    P = sphere_positions(ROBOT, SPHERES, prob.proposal[-1])
    c = P[SPHERES.indices_of("panda_link4"), :3].mean(axis=0)
    obs = np.broadcast_to(np.r_[c, 0.03], (34, 1, 4)).copy()
    assert certify(prob.proposal, obs, target_pose=prob.target_pose).min_clearance_m < 0
    local = refine(prob.proposal, obs, target_pose=prob.target_pose,
                   config=RefineConfig(terminal_ik=False, fallback_cold_start=False))
    assert not local.certified
    res = refine(prob.proposal, obs, target_pose=prob.target_pose)
    assert res.certified, res.message
    assert "IK goal" in res.message
    dense, steps = dense_clearance(res.q, obs, 0)
    assert steps >= RefineConfig().margin_m - 1e-9 and dense > 0
    assert check_limits(res.q, rest_start=True, rest_end=True).within


def test_end_effector_rigid_spheres():
    geom = get_refiner().geometry
    links = {SPHERES.links[i] for i in geom.ee_rigid}
    assert {"panda_hand", "panda_leftfinger", "panda_rightfinger"} <= links
    assert "panda_link6" not in links and "panda_link4" not in links
    # the centres in the end-effector frame reproduce the spheres at any configuration
    from hybrid_planner.robot.pose import transform_from_pose

    q = np.random.default_rng(5).uniform(ROBOT.limits.q_min, ROBOT.limits.q_max, (6, 7))
    T = transform_from_pose(ROBOT.ee_pose(q))
    P = sphere_positions(ROBOT, SPHERES, q)[:, geom.ee_rigid, :3]
    np.testing.assert_allclose(np.einsum("nij,sj->nsi", T[:, :3, :3], geom.ee_rigid_centers) + T[:, None, :3, 3], P,
                               atol=1e-9)


def test_target_clearance_bound_bounds_every_configuration_at_the_target():
    from hybrid_planner.refinement.certificate import target_clearance_bound

    cfg = RefineConfig()
    geom = get_refiner().geometry
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = rng.uniform(ROBOT.limits.q_min, ROBOT.limits.q_max)
        target = ROBOT.ee_pose(q)
        obs = np.concatenate([target[:3] + rng.normal(0, 0.15, (8, 3)), rng.uniform(0.02, 0.1, (8, 1))], axis=1)
        bound = target_clearance_bound(geom, target, obs, cfg)
        exact = signed_distances(sphere_positions(ROBOT, SPHERES, q), obs).min()
        assert exact <= bound + 1e-12
        # a configuration near q with its pose within the tolerance is bounded too
        q2 = q + rng.normal(0, 1e-3, 7)
        pe, ae = pose_error(ROBOT.ee_pose(q2), target)
        if pe <= cfg.target_tol_pos_m and ae <= cfg.target_tol_ang_rad:
            assert signed_distances(sphere_positions(ROBOT, SPHERES, q2, check_limits=False), obs).min() <= bound + 1e-12
    assert target_clearance_bound(geom, target, np.zeros((0, 4)), cfg) == np.inf


def test_occupied_target_is_reported_blocked(problems):
    prob = problems[0]
    target = prob.target_pose
    ball = np.broadcast_to(np.r_[target[:3], 0.05], (34, 1, 4))  # on the grasp point at every step
    res = refine(prob.proposal, ball, target_pose=target)
    assert not res.certified and res.target_blocked is True
    assert "occupied" in res.message
    assert "pushed to the target" not in res.message  # an occupied target is not pushed towards
    # the proof makes the collision-aware IK search pointless: it is not run (no verdict, no message) ...
    assert res.target_ik_clear is None and "collision-aware IK" not in res.message
    # ... and when run it agrees with the proof: both searches complete and find nothing clear
    from hybrid_planner.refinement.strategies import terminal_goal

    goal, complete = terminal_goal(get_refiner(), prob.proposal[-1], target, ball[-1])
    assert goal is None and complete
    clear = refine(prob.proposal, prob.obstacles, target_pose=target)
    assert clear.target_blocked is False
    assert clear.certified and clear.target_ik_clear in (None, True)
    assert refine(prob.proposal, prob.obstacles).target_blocked is None  # no target


def test_blocked_target_stops_at_the_first_safe_plan(problems):
    # stop_when_blocked_safe: no plan that reaches an occupied target can be certified, so the first safe
    # iterate is returned; the flag changes nothing where the target is free
    prob = problems[0]
    target = prob.target_pose
    ball = np.broadcast_to(np.r_[target[:3], 0.05], (34, 1, 4))
    on, off = RefineConfig(stop_when_blocked_safe=True), RefineConfig(stop_when_blocked_safe=False)
    fast = refine(prob.proposal, ball, target_pose=target, config=on)
    slow = refine(prob.proposal, ball, target_pose=target, config=off)
    assert fast.target_blocked is True and fast.status == "uncertified_target" and fast.certificate.safe
    assert fast.iterations < slow.iterations
    # safe, checked from the trajectory alone: clearance at every step and densely, within the limits
    dense, steps = dense_clearance(fast.q, ball, 0)
    assert steps >= on.margin_m - 1e-9 and dense >= on.path_margin_m - 1e-9
    assert check_limits(fast.q, on.limits, DT, rest_start=True, rest_end=True).within
    free = [refine(prob.proposal, prob.obstacles, target_pose=target, config=c) for c in (on, off)]
    np.testing.assert_array_equal(free[0].q, free[1].q)
    assert free[0].certified and free[0].target_blocked is False


def _short_proposal(prob):
    """The crafted proposal stopped halfway (its end 18-22 cm from the target)."""
    return min_jerk(prob.proposal[0], 0.5 * (prob.proposal[0] + prob.goal_q), prob.proposal.shape[0])


def test_target_push_reaches_a_target_the_l1_penalty_gave_up(problems):
    # a target weight too small to beat staying near the proposal: the SCP stops short; one more run
    # from its best iterate with the target slack weighted x10 reaches the target
    prob = problems[0]
    cfg = RefineConfig(w_target_slack=1.0, terminal_ik=False)
    off = refine(_short_proposal(prob), prob.obstacles, target_pose=prob.target_pose, config=cfg.replace(target_push=1.0))
    assert off.status == "uncertified_target" and off.target_pos_err_m > 0.1 and off.collision_free
    on = refine(_short_proposal(prob), prob.obstacles, target_pose=prob.target_pose, config=cfg)
    assert on.certified and on.target_pos_err_m <= cfg.target_tol_pos_m
    assert "pushed to the target" in on.message
    assert_meets_constraints(on, prob, cfg)


def test_missed_target_is_replanned_to_a_clear_ik_goal(problems):
    # with a target weight too small for the pose rows to matter, only the joint-goal re-plan to a
    # collision-aware IK configuration at the target reaches it
    prob = problems[0]
    cfg = RefineConfig(w_target_slack=1e-3, target_push=1.0)
    res = refine(_short_proposal(prob), prob.obstacles, target_pose=prob.target_pose, config=cfg)
    assert res.certified and res.target_ik_clear is True
    assert "collision-aware IK goal" in res.message
    assert_meets_constraints(res, prob, cfg)
    off = refine(_short_proposal(prob), prob.obstacles, target_pose=prob.target_pose,
                 config=cfg.replace(terminal_ik=False))
    assert off.status == "uncertified_target" and off.target_ik_clear is None


def test_target_push_settings():
    with pytest.raises(OutOfRangeError, match="target_push"):
        RefineConfig(target_push=0.5)
    # 1 turns it off; off or on, a plan that is certified needs no push
    prob = crafted_problem(2)
    a = refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose, config=RefineConfig(target_push=1.0))
    b = refine(prob.proposal, prob.obstacles, target_pose=prob.target_pose)
    assert a.certified and b.certified
    np.testing.assert_array_equal(a.q, b.q)
