"""Public planner API: Observation constructors, Planner pipeline, honest statuses, timings, errors."""

import numpy as np
import pytest

import hybrid_planner
from hybrid_planner import Observation, Planner, plan
from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.columns import COLLISION_AVOIDANCE_TABLE, GHOST_TABLE
from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError, UnknownNameError
from hybrid_planner.observation import make_history
from hybrid_planner.planner import LinearInterpolationPolicy, PolicyNotAvailableError
from hybrid_planner.refine import RefineConfig
from hybrid_planner.refinement.crafted import crafted_problem
from hybrid_planner.robot import load_panda
from hybrid_planner.smoothness import check_limits
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


@pytest.fixture(scope="module")
def prob():
    return crafted_problem(1)


def observation(prob, t, future=True):
    return Observation.from_parts(joints=prob.proposal[: t + 1], target=prob.target_pose,
                                  ghost_spheres=prob.obstacles[: t + 1], ghost_future=prob.obstacles if future else None)


def wide_rows(prob, episode=7, phase=2):
    """The phase as rows of the collision-avoidance table, built through the layout's names only."""
    L = COLLISION_AVOIDANCE_TABLE
    T = prob.proposal.shape[0]
    rows = np.zeros((T, L.n_columns))
    rows[:, L["episode"]] = episode
    rows[:, L["step"]] = np.arange(T)[:, None]
    rows[:, L["phase"]] = phase
    rows[:, L["target"]] = prob.target_pose
    rows[:, L["ee_pose"]] = ROBOT.ee_pose(prob.proposal)
    rows[:, L["joints"]] = np.concatenate([prob.proposal, np.full((T, 2), 0.04)], axis=1)
    rows[:, L["panda_spheres"]] = sphere_positions(ROBOT, SPHERES, prob.proposal).reshape(T, -1)
    rows[:, L["ghost_spheres"]] = prob.obstacles.reshape(T, -1)
    return rows


def test_public_imports():
    assert hybrid_planner.plan is plan and hybrid_planner.Planner is Planner
    assert hybrid_planner.Observation is Observation
    for name in ("plan", "Planner", "Observation", "PlanResult", "refine", "RefineConfig", "certify"):
        assert name in hybrid_planner.__all__


def test_observation_constructors_agree(prob):
    t = 5
    a = observation(prob, t, future=False)
    hist = make_history(t, prob.proposal[: t + 1], ROBOT.ee_pose(prob.proposal[: t + 1]), prob.target_pose,
                        prob.obstacles[: t + 1], sphere_positions(ROBOT, SPHERES, prob.proposal[: t + 1]))
    np.testing.assert_allclose(a.history, hist, atol=1e-12)
    b = Observation.from_history(hist)
    np.testing.assert_array_equal(b.history, a.history)
    assert b.t == t and b.q_current.tolist() == prob.proposal[t].tolist()
    rows = wide_rows(prob)
    c = Observation.from_rows(rows[: t + 1])
    np.testing.assert_allclose(c.history, hist, atol=1e-9)
    d = Observation.from_rows(rows, t=t, keep_future=True)
    np.testing.assert_allclose(d.history, hist, atol=1e-9)
    np.testing.assert_allclose(d.ghost_future, prob.obstacles)
    with pytest.raises(InputError, match="one episode"):
        bad = rows.copy()
        bad[3, COLLISION_AVOIDANCE_TABLE.index("episode")] = 8
        Observation.from_rows(bad)
    with pytest.raises(InputError, match="step"):
        Observation.from_rows(rows[1:])
    with pytest.raises(UnknownNameError, match="ghost_spheres"):
        Observation.from_rows(np.zeros((2, GHOST_TABLE.n_columns)), layout=GHOST_TABLE)
    with pytest.raises(ShapeError, match="ghost_spheres"):
        Observation.from_parts(joints=prob.proposal[:3], target=prob.target_pose, ghost_spheres=prob.obstacles[:2])
    with pytest.raises(OutOfRangeError, match="joints"):
        Observation.from_parts(joints=np.full((1, 7), 4.0), target=prob.target_pose, ghost_spheres=prob.obstacles[:1])


def test_planner_refines_to_a_certified_plan(prob):
    planner = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), refine=True, forecast="oracle")
    for t in (0, 6):
        obs = observation(prob, t)
        res = planner.plan(obs)
        assert res.status == "certified" and res.certified, res.message
        np.testing.assert_array_equal(res.q[: t + 1], prob.proposal[: t + 1])  # executed rows kept
        # checked without the solver: clearance against the true ghost, limits
        d = signed_distances(sphere_positions(ROBOT, SPHERES, res.q[t:]), prob.obstacles[t:]).min()
        assert d >= RefineConfig().margin_m - 1e-9
        assert check_limits(res.q[max(0, t - 2):], rest_start=t <= 2, rest_end=True).within
        assert set(res.timings) == {"diffusion_s", "ik_s", "forecast_s", "refine_s", "stop_s", "total_s"}
        parts = res.timings["diffusion_s"] + res.timings["ik_s"] + res.timings["forecast_s"] + res.timings["refine_s"]
        assert parts <= res.timings["total_s"] + 1e-6
        assert res.refine_result is not None and res.certificate.certified


def test_unrefined_plan_is_reported_honestly(prob):
    res = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), refine=False, forecast="oracle").plan(observation(prob, 0))
    assert not res.certified and res.status == "uncertified_collision"
    np.testing.assert_array_equal(res.q, res.proposal)
    assert res.refine_result is None and res.timings["refine_s"] > 0


def test_static_forecast_does_not_see_the_future(prob):
    # at t = 0 the static forecast keeps the ghost at home: the plan is certified against that forecast
    # only; checked against the truth it may collide, and the result's obstacles say what was used
    res = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="static").plan(observation(prob, 0, future=False))
    # (34, 61 (1 + hold_steps), 4): the hold copies of a static ghost are the same spheres again
    assert res.obstacles.shape == (34, 2 * prob.obstacles.shape[1], 4)
    np.testing.assert_array_equal(res.obstacles, np.broadcast_to(np.tile(prob.obstacles[0], (2, 1)), res.obstacles.shape))
    assert res.certified


def test_terminal_hold_sees_the_ghost_after_the_phase(prob):
    # the ghost is clear during the phase but steps onto the arm's final configuration one step after
    # it ends: with hold_steps=1 that plan must not be certified; hold_steps=0 ignores the row after
    far = np.zeros((34, 61, 4))
    far[..., :3], far[..., 3] = (3.0, 3.0, 3.0), 0.05
    base = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="oracle", hold_steps=0)
    obs0 = Observation.from_parts(joints=prob.proposal[:1], target=prob.target_pose, ghost_spheres=far[:1],
                                  ghost_future=far)
    ok = base.plan(obs0)
    assert ok.certified
    end = sphere_positions(ROBOT, SPHERES, ok.q[-1])
    after = far[-1:].copy()
    after[0, 0, :3], after[0, 0, 3] = ROBOT.ee_pose(ok.q[-1])[:3], 0.08  # a ball on the grasp target
    assert signed_distances(end, after[0]).min() < 0
    obs = Observation.from_parts(joints=prob.proposal[:1], target=prob.target_pose, ghost_spheres=far[:1],
                                 ghost_future=np.concatenate([far, after]))
    assert base.plan(obs).certified  # the row after the phase is not looked at
    held = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="oracle", hold_steps=1).plan(obs)
    # the ball sits on the target: no plan reaches it clear, so the plan stays clear and misses it
    assert not held.certified and held.status == "uncertified_target"
    assert held.certificate.safe and not held.certificate.target_reached
    final = sphere_positions(ROBOT, SPHERES, held.q[-1])
    assert signed_distances(final, after[0]).min() >= 0.01 - 1e-9
    assert held.obstacles.shape == (34, 122, 4)
    np.testing.assert_array_equal(held.obstacles[-1], np.concatenate([far[-1], after[0]]))
    with pytest.raises(OutOfRangeError, match="hold_steps"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), hold_steps=-1)


def test_deterministic(prob):
    planner = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="constant_velocity")
    obs = observation(prob, 10)
    a, b = planner.plan(obs), planner.plan(obs)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.status == b.status


class _Overshoot:
    """A policy whose proposal leaves the joint limits by a hair, and one that fails."""

    def __init__(self, base, nan=False):
        self.base, self.nan = base, nan

    def sample(self, history, n, generator):
        q = self.base.copy()
        q[20:, 0] = ROBOT.limits.q_max[0] + 1e-3
        if self.nan:
            q[:] = np.nan
        return np.repeat(q[None], n, axis=0)


def test_out_of_limit_and_failed_proposals(prob):
    res = Planner(deadline_s=None, horizon_steps=None, policy=_Overshoot(prob.proposal), forecast="oracle").plan(observation(prob, 0))
    assert res.proposal_clipped
    assert np.all(res.q <= ROBOT.limits.q_max + 1e-9)
    assert res.certified == res.certificate.certified
    bad = Planner(deadline_s=None, horizon_steps=None, policy=_Overshoot(prob.proposal, nan=True)).plan(observation(prob, 0))
    assert bad.status == "proposal_failed" and not bad.certified


def test_plan_uses_the_shipped_policy_or_says_none_is_installed(prob):
    from hybrid_planner.planner import DEFAULT_POLICY, POLICY_NAMES

    res = plan(observation(prob, 0, future=False))  # the default: linear proposal, auto forecast
    assert res.q.shape == (34, 7) and DEFAULT_POLICY == "linear"
    assert res.forecast in ("library", "bounded") and res.certificate.assumption is not None
    # a shipped learned proposal by name (the checkpoints are shipped: this must load, never skip)
    learned = Planner(policy="joint-transformer", deadline_s=None)
    assert type(learned.policy).__module__.startswith("hybrid_planner.policies")
    with pytest.raises(UnknownNameError, match="joint-transformer"):
        Planner(policy="joint-lstm")
    assert set(POLICY_NAMES) >= {"linear", "joint-transformer"}


def test_planner_errors(prob):
    with pytest.raises(InputError, match="refine"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), refine="yes")
    with pytest.raises(UnknownNameError, match="constant_velocity"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="kalman")
    with pytest.raises(InputError, match="policy"):
        Planner(deadline_s=None, horizon_steps=None, policy=object())
    with pytest.raises(InputError, match="ghost_future"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="oracle").plan(observation(prob, 0, future=False))
    with pytest.raises(InputError, match="Observation"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy()).plan(prob.proposal)


def test_ik_target_mode(prob):
    res = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="oracle", target_mode="ik").plan(observation(prob, 0))
    assert res.certified, res.message
    assert res.timings["ik_s"] > 0
    assert res.certificate.target_pos_err_m <= RefineConfig().target_tol_pos_m


def test_handover_history_keeps_the_plan_continuous(prob):
    # the arm arrives at the phase start still moving at 1.2 rad/s on every joint: planned from rest,
    # the accelerations across the handover break the limits; with the rows before the phase in the
    # refinement every difference across it is within the limits
    from hybrid_planner.smoothness import finite_differences

    q0 = prob.proposal[0]
    v = 1.2 * np.sign(prob.proposal[-1] - q0)  # moving towards the goal
    dt = RefineConfig().dt
    before = q0 - v * dt * np.arange(3, 0, -1)[:, None]
    far = np.zeros((34, 61, 4))
    far[..., :3], far[..., 3] = (3.0, 3.0, 3.0), 0.05
    obs = Observation(0, prob.proposal[:1], ROBOT.ee_pose(prob.proposal[:1]), prob.target_pose, far[:1],
                      sphere_positions(ROBOT, SPHERES, prob.proposal[:1]), ghost_future=far, joints_before=before)
    lim = RefineConfig().limits
    for h, ok in ((0, False), (3, True)):
        res = Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), forecast="oracle", history_steps=h).plan(obs)
        assert res.certified and res.history_rows == h, res.message
        assert res.refine_result.q.shape == (34 + h, 7)
        np.testing.assert_array_equal(res.refine_result.q[h:], res.q)
        _, a, j = finite_differences(np.vstack([before, res.q]), dt)
        # rows 0..2 are before the phase, row 3 = q[0]: the differences that span the handover
        within = np.all(np.abs(a[2:4]) <= lim.a_max * (1 + 1e-6)) and np.all(np.abs(j[1:4]) <= lim.j_max * (1 + 1e-6))
        assert bool(within) is ok
    with pytest.raises(OutOfRangeError, match="history_steps"):
        Planner(deadline_s=None, horizon_steps=None, policy=LinearInterpolationPolicy(), history_steps=4)


def test_refinement_time_limit_without_a_deadline_is_reported(prob):
    # no Planner deadline, only the refinement's own max_time_s runs out: the message says which bound
    # was reached (this used to raise a TypeError formatting deadline_s=None)
    planner = Planner(policy=LinearInterpolationPolicy(), deadline_s=None, refine=RefineConfig(max_time_s=1e-6),
                      forecast="static", reachable_steps=0)
    res = planner.plan(observation(prob, 0, future=False))
    assert res.out_of_time
    assert "RefineConfig.max_time_s reached" in res.message
    assert "deadline" not in res.message.split("(")[-1]
