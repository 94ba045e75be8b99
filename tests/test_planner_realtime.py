"""The real-time default: the "auto" forecast's choice, the stated assumption, the verified stopping
trajectory, the strict reachable-set flag, the receding collision horizon, and typed errors for every
new option. Checked against independent sphere distances and finite differences, never the solver."""

import numpy as np
import pytest

from hybrid_planner import Observation, Planner
from hybrid_planner.robot.collision import signed_distances
from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError
from hybrid_planner.forecast import BoundedForecast, CommittedPlanForecast, make_forecast
from hybrid_planner.robot.limits import DT, PLANNING_LIMITS
from hybrid_planner.robot.mesh_distance import apply_placement_spheres
from hybrid_planner.planner import LinearInterpolationPolicy
from hybrid_planner.refine import RefineConfig, certify
from hybrid_planner.refinement.stopping import braking_proposal
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.smoothness import check_limits
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")
MARGIN = RefineConfig().margin_m


def ghost_at(q, placement="mirror_x", x_offset=1.0):
    """(61, 4) world spheres of the other Panda at joints ``q``, placed like the scenes place it."""
    return apply_placement_spheres(sphere_positions(ROBOT, SPHERES, q, check_limits=False), placement, x_offset)


def home_target():
    return ROBOT.ee_pose(HOME_Q)


class FixedPolicy:
    """Proposes the same (34, 7) trajectory every call."""

    def __init__(self, q):
        self.q = np.asarray(q, dtype=float)

    def sample(self, history, n=1, generator=None):
        return np.repeat(self.q[None], n, axis=0)


# ---------------------------------------------------------------------------- the auto forecast
def test_auto_takes_the_committed_plan_then_the_library_then_the_bounded_forecast():
    g = np.repeat(ghost_at(HOME_Q)[None], 2, axis=0)  # the other arm at home, seen for two steps
    q = np.repeat(HOME_Q[None], 2, axis=0)
    planner = Planner(policy=LinearInterpolationPolicy(), deadline_s=None)
    res = planner.plan(Observation.from_parts(joints=q, target=home_target(), ghost_spheres=g))
    assert res.forecast == "library" and res.certificate.assumption.forecast == "library"
    plan_spheres = np.repeat(g[:1], 35, axis=0)
    res = planner.plan(Observation.from_parts(joints=q, target=home_target(), ghost_spheres=g, other_plan=plan_spheres))
    assert res.forecast == "committed"
    np.testing.assert_array_equal(res.obstacles[5, :61], g[0])  # planned against the committed plan's rows
    moved = g.copy()
    moved[..., 1] += 0.4  # base 40 cm off any placement the recordings know
    res = planner.plan(Observation.from_parts(joints=q, target=home_target(), ghost_spheres=moved))
    assert res.forecast == "bounded" and res.reachable_safe is None  # the strict flag needs a recognised arm
    text = str(res.certificate.assumption)
    assert "'bounded'" in text and "1.00 cm" in text


def test_assumption_states_the_receding_horizon():
    g = ghost_at(HOME_Q)[None]
    obs = Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=g)
    a = Planner(policy=LinearInterpolationPolicy(), forecast="static", deadline_s=None, horizon_steps=10).plan(obs)
    assert (a.certificate.assumption.first_step, a.certificate.assumption.last_step) == (0, 10)
    assert a.certificate.assumption.hold_steps == 0
    b = Planner(policy=LinearInterpolationPolicy(), forecast="static", deadline_s=None, horizon_steps=None).plan(obs)
    assert b.certificate.assumption.last_step == 33 and b.certificate.assumption.hold_steps == 1


def test_a_horizon_that_would_leave_only_the_last_step_unchecked_reaches_the_phase_end():
    from hybrid_planner.planner import END_TAIL_STEPS, covered_until

    # the call after could move the arm by one step only: too little to mend the last configuration
    assert END_TAIL_STEPS == 1
    assert covered_until(23, 8) == 31 and covered_until(24, 8) is None and covered_until(25, 8) is None
    assert covered_until(0, 8) == 8 and covered_until(24, None) is None and covered_until(30, 1) == 31
    assert covered_until(31, 1) is None and covered_until(32, 1) is None
    q = np.repeat(HOME_Q[None], 25, axis=0)
    g = np.repeat(ghost_at(HOME_Q)[None], 25, axis=0)
    obs = Observation.from_parts(joints=q, target=home_target(), ghost_spheres=g)
    a = Planner(policy=LinearInterpolationPolicy(), forecast="static", deadline_s=None).plan(obs)  # t = 24, 8 steps
    assert (a.certificate.assumption.first_step, a.certificate.assumption.last_step) == (24, 33)
    assert a.certificate.assumption.hold_steps == 1


# ---------------------------------------------------------------------------- the strict flag
def test_reachable_flag_is_false_beside_the_other_arm_although_certified_against_the_forecast():
    # both arms at home, 1 m apart at the base: clear of a ghost that stands still, but the other arm
    # could reach our hand within 0.1 s at its datasheet accelerations
    g = np.repeat(ghost_at(HOME_Q)[None], 2, axis=0)
    q = np.repeat(HOME_Q[None], 2, axis=0)
    res = Planner(policy=LinearInterpolationPolicy(), forecast="static", deadline_s=None).plan(
        Observation.from_parts(joints=q, target=home_target(), ghost_spheres=g))
    assert res.certified and res.reachable_safe is False
    assert res.reachable.steps == 1 and res.reachable.clearance_lb_m < 0 and "datasheet" in res.reachable.assumption


def test_reachable_flag_is_true_when_the_other_arm_is_out_of_reach():
    g = np.repeat(ghost_at(HOME_Q, x_offset=2.5)[None], 2, axis=0)
    q = np.repeat(HOME_Q[None], 2, axis=0)
    where = {"library": {"placement": "mirror_x", "x_offset": 2.5}}  # where the other arm stands
    planner = Planner(policy=LinearInterpolationPolicy(), deadline_s=None, forecast_kwargs=where, reachable_steps=2)
    res = planner.plan(Observation.from_parts(joints=q, target=home_target(), ghost_spheres=g))
    assert res.forecast == "library"
    assert res.reachable_safe is True and res.reachable.steps == 2
    assert res.reachable.clearance_lb_m > 0
    assert res.reachable is res.reachable  # computed once


# ---------------------------------------------------------------------------- the stopping trajectory
def moving_observation(v=0.6, t=8):
    """Our arm turning joint 1 at ``v`` rad/s for ``t`` steps; a static obstacle on its way, 1.4 s ahead."""
    q = np.repeat(HOME_Q[None], 34, axis=0)
    q[:, 0] = np.clip(-0.8 + v * DT * np.arange(34), -2.8, 2.8)
    ahead = sphere_positions(ROBOT, SPHERES, q[t + 14])
    hand = ahead[np.array([i for i, ln in enumerate(SPHERES.links) if ln == "panda_hand"])]
    obstacle = np.array([[*hand[:, :3].mean(axis=0), 0.04]])
    ghost = np.repeat(np.repeat(obstacle, 61, axis=0)[None], t + 1, axis=0)  # 61 copies: a 61-sphere "arm"
    obs = Observation.from_parts(joints=q[: t + 1], target=ROBOT.ee_pose(q[-1]), ghost_spheres=ghost)
    return obs, q, obstacle


def test_braking_proposal_is_within_the_limits_and_comes_to_rest():
    _, q, _ = moving_observation()
    b = braking_proposal(q[:9], 34, PLANNING_LIMITS)
    np.testing.assert_array_equal(b[:9], q[:9])
    rep = check_limits(b[6:], PLANNING_LIMITS, DT, rest_start=False, rest_end=True)
    assert rep.within, rep
    assert np.allclose(b[-6:], b[-1])  # held at rest
    assert np.all(np.diff(b[8:, 0]) >= -1e-12)  # brakes along the motion, never back
    with pytest.raises(ShapeError, match="q_executed"):
        braking_proposal(q, 34, PLANNING_LIMITS)


def test_no_safe_plan_in_time_gives_a_verified_stop():
    obs, q, obstacle = moving_observation()
    # the proposal keeps turning into the obstacle; a refinement budget too short for any QP solve
    # (the call's deadline leaves time to check the stop: a stop that was not checked is no stop)
    no_time = RefineConfig(max_time_s=1e-9)
    res = Planner(policy=FixedPolicy(q), forecast="static", refine=no_time, deadline_s=1.0, reachable_steps=0).plan(obs)
    assert res.status == "fallback_stop" and not res.certified and res.safe and res.out_of_time
    stop = res.q
    np.testing.assert_array_equal(stop[:9], q[:9])
    # independently: clear of the obstacle at every step after now, within the limits, at rest at the end
    d = signed_distances(sphere_positions(ROBOT, SPHERES, stop[8:]), obstacle).min()
    assert d >= MARGIN
    assert check_limits(stop[6:], PLANNING_LIMITS, DT, rest_start=False, rest_end=True).within
    assert np.allclose(stop[-5:], stop[-1])
    # the proposal itself was not safe: it reaches into the obstacle
    assert signed_distances(sphere_positions(ROBOT, SPHERES, q[8:]), obstacle).min() < 0


def test_a_stop_that_is_not_clear_is_not_called_a_stop():
    obs, q, _ = moving_observation()
    # an obstacle on the arm now: neither the plan nor any stop can be clear
    here = sphere_positions(ROBOT, SPHERES, q[8])[40]
    ghost = np.repeat(np.repeat(np.array([[*here[:3], 0.05]]), 61, axis=0)[None], 9, axis=0)
    obs = Observation.from_parts(joints=q[:9], target=ROBOT.ee_pose(q[-1]), ghost_spheres=ghost)
    res = Planner(policy=FixedPolicy(q), forecast="static", refine=RefineConfig(max_time_s=1e-9), deadline_s=1.0,
                  reachable_steps=0).plan(obs)
    assert res.status == "uncertified_collision" and not res.safe and not res.certified
    # and with no time to check anything, nothing is called safe either
    res = Planner(policy=FixedPolicy(q), forecast="static", deadline_s=1e-6, reachable_steps=0).plan(obs)
    assert not res.safe and not res.certified and res.out_of_time


# ---------------------------------------------------------------------------- the receding horizon
def test_collision_horizon_checks_only_the_steps_up_to_it():
    _, q, obstacle = moving_observation()
    obs = np.repeat(obstacle[None], 34, axis=0)
    hit = int(np.argmax(signed_distances(sphere_positions(ROBOT, SPHERES, q), obstacle).reshape(34, -1).min(axis=1) < 0))
    assert 10 < hit < 30
    assert not certify(q, obs, n_fixed=9).collision_free
    assert certify(q, obs, n_fixed=9, collision_horizon=hit - 2).collision_free
    assert not certify(q, obs, n_fixed=9, collision_horizon=hit + 1).collision_free
    with pytest.raises(OutOfRangeError, match="collision_horizon"):
        certify(q, obs, n_fixed=9, collision_horizon=4)


# ---------------------------------------------------------------------------- forecasts
def test_bounded_forecast_known_answer():
    g = ghost_at(HOME_Q)
    v = np.array([0.2, -0.1, 0.05])
    seen = np.stack([g, g.copy()])
    seen[1, :, :3] += v * DT
    f = BoundedForecast(max_growth_m=0.1, max_extrapolation_s=0.3)
    out = f(seen, horizon=8)
    ahead = np.arange(1, 7) * DT
    np.testing.assert_allclose(out[2:, :, :3], seen[1, :, :3] + np.minimum(ahead, 0.3)[:, None, None] * v, atol=1e-12)
    A = BoundedForecast.sphere_acceleration_bound()
    grow = np.minimum(0.5 * A[None] * ahead[:, None] * (ahead[:, None] + DT), 0.1)
    np.testing.assert_allclose(out[2:, :, 3] - g[:, 3], grow, atol=1e-12)
    assert A.shape == (61,) and np.all(A >= 0) and A.max() > 10  # the hand: tens of m/s^2
    with pytest.raises(ShapeError, match="observed"):
        f(seen[:, :10])
    with pytest.raises(OutOfRangeError, match="max_growth_m"):
        BoundedForecast(max_growth_m=-1)


def test_committed_forecast_uses_the_plan_after_the_seen_rows():
    plan = np.random.default_rng(0).uniform(0, 1, (35, 61, 4))
    seen = plan[:3] + 0.01
    out = make_forecast("committed", truth=plan, tracking_margin_m=0.02)(seen, horizon=35)
    np.testing.assert_array_equal(out[:3], seen)
    np.testing.assert_allclose(out[3:, :, :3], plan[3:, :, :3])
    np.testing.assert_allclose(out[3:, :, 3], plan[3:, :, 3] + 0.02)
    with pytest.raises(InputError, match="truth"):
        make_forecast("committed")
    bad = plan.copy()
    bad[4, 2, 3] = -0.1
    with pytest.raises(OutOfRangeError, match="plan"):
        CommittedPlanForecast(bad)


# ---------------------------------------------------------------------------- typed errors
@pytest.mark.parametrize("kwargs, field", [
    ({"deadline_s": 0.0}, "deadline_s"), ({"deadline_s": -1}, "deadline_s"), ({"deadline_s": "fast"}, "deadline_s"),
    ({"deadline_s": 11}, "deadline_s"), ({"deadline_s": float("nan")}, "deadline_s"),
    ({"horizon_steps": 0}, "horizon_steps"), ({"horizon_steps": 34}, "horizon_steps"),
    ({"reachable_steps": 9}, "reachable_steps"), ({"reachable_steps": True}, "reachable_steps"),
    ({"torch_threads": 0}, "torch_threads"), ({"blas_threads": 0}, "blas_threads"), ({"forecast": "kalman"}, "forecast"),
    ({"forecast_kwargs": {"oracle": {}}}, "forecast_kwargs"), ({"forecast_kwargs": {"bounded": 3}}, "bounded"),
    ({"forecast_kwargs": {"bounded": {"max_growth_m": -1}}}, "max_growth_m"),
    ({"forecast_kwargs": {"library": {"radius": 0.1}}}, "radius_growth_m_per_s"),
    ({"forecast_kwargs": {"committed": {"tracking_margin_m": -0.01}}}, "tracking_margin_m"),
    ({"forecast_kwargs": {"committed": {"margin": 0.01}}}, "tracking_margin_m"),
])
def test_new_options_are_validated(kwargs, field):
    with pytest.raises(InputError, match=field):
        Planner(policy=LinearInterpolationPolicy(), **kwargs)


def test_plan_runs_blas_on_the_threads_asked_and_restores_them():
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    seen = []

    class Recording(LinearInterpolationPolicy):
        def sample(self, history, n=1, generator=None):
            seen.append(blas_threads())
            return super().sample(history, n, generator)

    before = blas_threads()
    obs = Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=ghost_at(HOME_Q))
    Planner(policy=Recording(), deadline_s=None, blas_threads=1).plan(obs)
    assert seen[-1] and all(n == 1 for n in seen[-1])
    assert blas_threads() == before
    Planner(policy=Recording(), deadline_s=None, blas_threads=None).plan(obs)
    assert seen[-1] == before


def test_other_plan_is_validated():
    g = ghost_at(HOME_Q)[None]
    with pytest.raises(ShapeError, match="other_plan"):
        Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=g, other_plan=g)
    bad = np.repeat(g, 34, axis=0)
    bad[3, 0, 3] = -0.01
    with pytest.raises(OutOfRangeError, match="other_plan"):
        Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=g, other_plan=bad)
    with pytest.raises(ShapeError, match="other_plan"):
        Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=g,
                               other_plan=np.zeros((34, 10, 4)))
    with pytest.raises(InputError, match="committed"):
        Planner(policy=LinearInterpolationPolicy(), forecast="committed").plan(
            Observation.from_parts(joints=HOME_Q[None], target=home_target(), ghost_spheres=g))


# ---------------------------------------------------------------------------- budgets below the planner
def test_refine_and_ik_stop_at_their_deadline():
    import time

    from hybrid_planner.robot.ik import solve_ik
    from hybrid_planner.refine import refine

    obs, q, obstacle = moving_observation()
    obst = np.repeat(obstacle[None], 34, axis=0)
    past = time.perf_counter()  # already over: anytime means no QP solve starts
    r = refine(q, obst, q_executed=q[:9], target_pose=ROBOT.ee_pose(q[-1]), deadline=past)
    assert r.out_of_time and r.iterations == 0 and not r.certified
    np.testing.assert_array_equal(r.q, q)  # the best so far: the proposal, flagged
    free = refine(q, obst, q_executed=q[:9], target_pose=ROBOT.ee_pose(q[-1]))
    assert not free.out_of_time and free.iterations > 0
    for bad in (float("nan"), "soon", True):
        with pytest.raises(OutOfRangeError, match="deadline"):
            refine(q, obst, q_executed=q[:9], deadline=bad)
    from hybrid_planner.robot.ik import IKConfig

    # every solution collides with a sphere around the whole arm: the search would use all restarts
    blocker = np.array([[0.0, 0.0, 0.5, 1.5]])
    cfg = IKConfig(max_restarts=6)
    full = solve_ik(home_target(), obstacle_spheres=blocker, config=cfg)
    cut = solve_ik(home_target(), obstacle_spheres=blocker, config=cfg, deadline=time.perf_counter())
    assert not full.success and full.restarts == 6
    assert not cut.success and cut.restarts == 0 and "deadline" in cut.message
    with pytest.raises(OutOfRangeError, match="deadline"):
        solve_ik(home_target(), deadline=float("inf"))


# ---------------------------------------------------------------------------- stages under the deadline
class SlowPolicy:
    """The linear policy after a ``delay_s`` sleep; counts its calls."""

    def __init__(self, delay_s):
        self.inner, self.delay_s, self.calls = LinearInterpolationPolicy(), delay_s, 0

    def sample(self, history, n=1, generator=None):
        import time

        self.calls += 1
        time.sleep(self.delay_s)
        return self.inner.sample(history, n, generator)


class SlowForecast:
    """A forecast that takes ``delay_s`` longer than the one it wraps (everything else delegated)."""

    def __init__(self, inner, delay_s):
        self.inner, self.delay_s, self.calls = inner, delay_s, 0

    def __call__(self, *args, **kwargs):
        import time

        self.calls += 1
        time.sleep(self.delay_s)
        return self.inner(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def at_home_observation():
    g = np.repeat(ghost_at(HOME_Q)[None], 2, axis=0)
    q = np.repeat(HOME_Q[None], 2, axis=0)
    q[1, 0] += 0.02  # moving: joint 1 at 0.2 rad/s
    target = ROBOT.ee_pose(HOME_Q + np.array([0.3, 0.1, 0, 0, 0, 0, 0]))
    return Observation.from_parts(joints=q, target=target, ghost_spheres=g)


def test_a_policy_slower_than_the_deadline_is_replaced_by_the_braking_proposal():
    obs = at_home_observation()
    slow = SlowPolicy(0.2)
    planner = Planner(policy=slow, deadline_s=0.05, reachable_steps=0)
    first, second = planner.plan(obs), planner.plan(obs)  # the first measurement (one-off costs) is not kept
    assert slow.calls == 2 and "policy was not run" not in first.message + second.message
    res = planner.plan(obs)  # now the policy's 200 ms are known not to fit 50 ms
    assert slow.calls == 2 and res.out_of_time and "policy was not run" in res.message
    cfg = planner.refiner.config
    np.testing.assert_array_equal(res.proposal, braking_proposal(obs.joints, 34, cfg.limits, cfg.dt))
    np.testing.assert_array_equal(res.q[:2], obs.joints)
    # without a deadline the estimate is never read: the policy always runs
    free = Planner(policy=slow, deadline_s=None, reachable_steps=0)
    for _ in range(3):
        free.plan(obs)
    assert slow.calls == 5


def test_a_library_forecast_slower_than_the_deadline_gives_way_to_the_bounded_one():
    obs = at_home_observation()
    planner = Planner(policy=LinearInterpolationPolicy(), deadline_s=0.05, reachable_steps=0)
    assert planner.plan(obs).forecast == "library"  # the first measurement (one-off costs) is not kept
    planner._library = SlowForecast(planner._library, 0.2)
    assert planner.plan(obs).forecast == "library" and planner._library.calls == 1  # now its 200 ms are known
    res = planner.plan(obs)
    assert res.forecast == "bounded" and res.certificate.assumption.forecast == "bounded"
    assert res.out_of_time and "bounded forecast instead of the motion library" in res.message
    assert planner._library.calls == 1


def test_stop_extension_is_validated_and_bounds_the_stop():
    for bad in (-0.01, 1.5, float("nan"), True, "0.1"):
        with pytest.raises(OutOfRangeError, match="stop_extension_s"):
            Planner(policy=LinearInterpolationPolicy(), stop_extension_s=bad)
    # nothing safe by the deadline: the stop gets the extension, and no more
    obs, q, _ = moving_observation()
    planner = Planner(policy=FixedPolicy(q), forecast="static", refine=RefineConfig(max_time_s=1e-9), deadline_s=0.02,
                      stop_extension_s=0.5, reachable_steps=0)
    planner.warmup(obs)  # compiled kernels: the first call's compilation is no part of a budget
    res = planner.plan(obs)
    assert res.status == "fallback_stop" and res.safe and not res.certified
    assert res.timings["total_s"] < 0.02 + 0.5 + 0.1  # the extended bound, with room for a loaded machine
