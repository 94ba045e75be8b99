"""hybrid_planner.proposal_scoring against independent references: per-step clearances by brute force
over the certificate's sphere positions, the limit and target terms against the certificate's own
verdicts, the order, determinism, typed errors, and the Planner hook (select="score")."""

from __future__ import annotations

import numpy as np
import pytest

from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError
from hybrid_planner.proposal_scoring import (ProposalScores, ScoreWeights, collision_shortfall, limit_excess,
                                             score_proposals, step_clearances, target_miss, with_executed)
from hybrid_planner.refinement.certificate import _target_verdict, planned_limits
from hybrid_planner.refinement.config import RefineConfig
from hybrid_planner.refinement.scp import get_refiner


@pytest.fixture(scope="module")
def geom():
    return get_refiner(RefineConfig()).geometry


@pytest.fixture(scope="module")
def problem(geom):
    """Five noisy trajectories (34 steps) from home towards a target, and a moving 61-sphere 'ghost'."""
    from hybrid_planner.robot import HOME_Q

    rng = np.random.default_rng(3)
    lim = geom.robot.limits
    q0 = np.asarray(HOME_Q)
    q1 = np.clip(q0 + rng.uniform(-0.8, 0.8, 7), lim.q_min + 0.05, lim.q_max - 0.05)
    w = np.linspace(0, 1, 34)[None, :, None]
    q = (1 - w) * q0 + w * q1 + 0.05 * rng.standard_normal((5, 34, 7)) * np.sin(np.pi * w)
    q[:, 0] = q0
    ghost_q = np.clip(q0 + rng.uniform(-0.5, 0.5, 7), lim.q_min, lim.q_max)
    g = geom.positions(np.repeat(ghost_q[None], 34, axis=0))
    g[..., 0] = 0.75 - g[..., 0]  # a mirrored arm in reach
    g[..., 0] += np.linspace(0.0, -0.25, 34)[:, None]  # moving towards us
    target = geom.robot.ee_pose(q1)
    return q, g, target


def brute_clearances(geom, q, obstacles, steps):
    """(n, K) by explicit loops over the certificate geometry's sphere positions (all pairs)."""
    out = np.empty((q.shape[0], steps.size))
    for i in range(q.shape[0]):
        P = geom.positions(q[i, steps])
        for k, s in enumerate(steps):
            a, b = P[k], obstacles[s]
            d = np.linalg.norm(a[:, None, :3] - b[None, :, :3], axis=-1) - a[:, None, 3] - b[None, :, 3]
            out[i, k] = d.min()
    return out


def test_step_clearances_match_brute_force(geom, problem):
    q, g, _ = problem
    steps = np.arange(0, 34)
    d = step_clearances(geom, q, g, steps)
    assert d.shape == (5, 34)
    np.testing.assert_allclose(d, brute_clearances(geom, q, g, steps), atol=1e-9)
    assert (d < 0.05).any(), "the fixture should bring the arms close"


def test_collision_term_is_the_summed_margin_shortfall(geom, problem):
    q, g, target = problem
    cfg = RefineConfig()
    sc = score_proposals(geom, q, g, n_fixed=1, target_pose=target, config=cfg)
    d = brute_clearances(geom, q, g, np.arange(0, 34))
    want = np.array([sum(max(0.0, cfg.margin_m - x) for x in row) for row in d])
    np.testing.assert_allclose(sc.collision, want, atol=1e-9)
    np.testing.assert_allclose(sc.min_clearance, d.min(axis=1), atol=1e-9)
    np.testing.assert_allclose(collision_shortfall(d, cfg.margin_m), want, atol=1e-12)


def test_horizon_limits_the_checked_steps(geom, problem):
    q, g, _ = problem
    sc = score_proposals(geom, q, g, n_fixed=3, until=10)
    np.testing.assert_array_equal(sc.steps, np.arange(2, 11))
    d = brute_clearances(geom, q, g, np.arange(2, 11))
    np.testing.assert_allclose(sc.min_clearance, d.min(axis=1), atol=1e-9)


@pytest.mark.parametrize("n_fixed", [1, 2, 5])
def test_limit_term_equals_the_certificates(geom, problem, n_fixed):
    q, _, _ = problem
    cfg = RefineConfig()
    got = limit_excess(q, n_fixed, cfg.limits, cfg.dt, rest_start=cfg.rest_start, rest_end=cfg.rest_end)
    for i in range(q.shape[0]):
        rep = planned_limits(q[i], n_fixed, cfg.limits, cfg)
        want = sum(float(r.max() - 1.0) for r, c in ((rep.ratio_v, rep.violations_v), (rep.ratio_a, rep.violations_a),
                                                     (rep.ratio_j, rep.violations_j)) if c)
        assert got[i] == pytest.approx(want, abs=1e-9)
    # positions outside the range add their excess (rad)
    bad = q[:1].copy()
    bad[0, 20, 3] = cfg.limits.q_max[3] + 0.2
    rep = planned_limits(bad[0], n_fixed, cfg.limits, cfg)
    want = sum(float(r.max() - 1.0) for r, c in ((rep.ratio_v, rep.violations_v), (rep.ratio_a, rep.violations_a),
                                                 (rep.ratio_j, rep.violations_j)) if c) + 0.2
    assert not rep.position_ok
    assert limit_excess(bad, n_fixed, cfg.limits, cfg.dt)[0] == pytest.approx(want, abs=1e-9)


def test_smooth_trajectory_has_no_limit_excess(geom):
    from hybrid_planner.robot import HOME_Q
    from hybrid_planner.smoothness import min_jerk

    q = min_jerk(np.asarray(HOME_Q), np.asarray(HOME_Q) + 0.1, 34)[None]
    cfg = RefineConfig()
    assert limit_excess(q, 1, cfg.limits, cfg.dt)[0] == 0.0


def test_target_term_equals_the_certificates(geom, problem):
    q, _, target = problem
    cfg = RefineConfig()
    miss, pe, ae = target_miss(geom.robot, q[:, -1], target, cfg.target_tol_pos_m, cfg.target_tol_ang_rad)
    for i in range(q.shape[0]):
        _, pe_ref, ae_ref, verdict = _target_verdict(geom.robot, q[i, -1], target, cfg)
        assert pe[i] == pytest.approx(pe_ref, abs=1e-9)
        assert ae[i] == pytest.approx(ae_ref, abs=1e-6)
        assert miss[i] == pytest.approx(sum(verdict.terms), abs=1e-6)
    m0, _, _ = target_miss(geom.robot, q[:, -1], None, 0.005, 0.05)
    assert np.all(m0 == 0)


def test_total_order_and_weights(geom, problem):
    q, g, target = problem
    w = ScoreWeights(collision=2.0, limits=0.5, target=3.0)
    sc = score_proposals(geom, q, g, n_fixed=1, target_pose=target, weights=w)
    np.testing.assert_allclose(sc.total, 2.0 * sc.collision + 0.5 * sc.limits + 3.0 * sc.target, rtol=1e-12)
    assert np.all(np.diff(sc.total[sc.order]) >= 0)
    assert sc.best == sc.order[0] and list(sc.top(2)) == list(sc.order[:2])
    # ties (all-zero weights) go to the larger least clearance, then the lower index
    tie = score_proposals(geom, q, g, n_fixed=1, weights=ScoreWeights(0.0, 0.0, 0.0))
    assert list(tie.order) == list(np.lexsort((np.arange(5), -tie.min_clearance)))


def test_deterministic_and_no_obstacles(geom, problem):
    q, g, target = problem
    a = score_proposals(geom, q, g, n_fixed=1, target_pose=target)
    b = score_proposals(geom, q.copy(), g.copy(), n_fixed=1, target_pose=target)
    for f in ("total", "collision", "min_clearance", "limits", "target", "order"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    none = score_proposals(geom, q, np.zeros((34, 0, 4)), n_fixed=1)
    assert np.all(np.isinf(none.min_clearance)) and np.all(none.collision == 0)
    assert isinstance(a, ProposalScores)


def test_with_executed(geom, problem):
    q, _, _ = problem
    ex = np.vstack([q[0, :2] + 0.01, q[0, :3]])  # 2 history rows, then 3 executed rows
    out, clipped = with_executed(q, ex, history_rows=2, limits=geom.robot.limits)
    assert out.shape == (5, 36, 7)
    np.testing.assert_array_equal(out[:, :5], np.broadcast_to(ex, (5, 5, 7)))
    np.testing.assert_array_equal(out[:, 5:], np.clip(q[:, 3:], geom.robot.limits.q_min, geom.robot.limits.q_max))
    assert clipped.shape == (5,)


def test_typed_errors(geom, problem):
    q, g, target = problem
    with pytest.raises(ShapeError):
        score_proposals(geom, q[0], g, n_fixed=1)
    with pytest.raises(ShapeError):
        score_proposals(geom, q, g[:10], n_fixed=1)
    bad = q.copy()
    bad[0, 3, 2] = np.nan
    with pytest.raises(InputError):
        score_proposals(geom, bad, g, n_fixed=1)
    with pytest.raises(OutOfRangeError):
        score_proposals(geom, q, g, n_fixed=0)
    with pytest.raises(OutOfRangeError):
        score_proposals(geom, q, g, n_fixed=5, until=2)
    neg = g.copy()
    neg[0, 0, 3] = -0.1
    with pytest.raises(OutOfRangeError):
        score_proposals(geom, q, neg, n_fixed=1)
    with pytest.raises(OutOfRangeError):
        score_proposals(geom, q, g, n_fixed=1, target_pose=np.r_[target[:3], 1.0, 1.0, 0.0, 0.0])
    with pytest.raises(OutOfRangeError):
        ScoreWeights(collision=-1.0)
    with pytest.raises(OutOfRangeError):
        ScoreWeights(limits=float("nan"))
    with pytest.raises(InputError):
        score_proposals(geom, q, g, n_fixed=1, weights={"collision": 1.0})
    with pytest.raises(InputError):
        score_proposals(geom, q, g, n_fixed=1, config="default")


class _FixedPolicy:
    """A numpy policy returning the given proposals (the first one bad: straight through an obstacle)."""

    uses_torch = False

    def __init__(self, q):
        self.q = q

    def sample(self, history, n, generator):
        return self.q[:n].copy()


def test_planner_hook_orders_by_score_and_keeps_the_default():
    from hybrid_planner.observation import Observation
    from hybrid_planner.planner import Planner
    from hybrid_planner.robot import HOME_Q

    from hybrid_planner.robot import load_panda

    q0 = np.asarray(HOME_Q)
    rng = np.random.default_rng(0)
    q = np.repeat(q0[None, None], 4, axis=0).repeat(34, axis=1)
    bump = np.sin(np.linspace(0, np.pi, 34))[None, :, None]
    q[[0, 1]] += 0.05 * rng.standard_normal((2, 34, 7)) * bump  # far over the jerk limit
    q[3] += 0.002 * rng.standard_normal((34, 7)) * bump[0]
    q[:, 0] = q0  # proposal 2 stays at home: certified, score 0

    target = load_panda().ee_pose(q0)
    obs = Observation.from_state(q0, target, q0, placement="mirror_x")
    with pytest.raises(InputError):
        Planner(policy=_FixedPolicy(q), select="best")
    with pytest.raises(InputError):
        Planner(policy=_FixedPolicy(q), select="score", top_k=0)
    kw = dict(forecast="static", deadline_s=None, reachable_steps=0, refine=False, n_samples=4)
    default = Planner(policy=_FixedPolicy(q), **kw)
    assert default.select == "order" and default.top_k is None
    r0 = default.plan(obs)
    assert "score_s" not in r0.timings
    scored = Planner(policy=_FixedPolicy(q), select="score", top_k=1, **kw)
    r1 = scored.plan(obs)
    assert "score_s" in r1.timings
    # the chosen candidate is the score's best (computed here independently with the same inputs)
    call = scored._prepare(obs, __import__("time").perf_counter())
    qx, _ = with_executed(call.proposals, call.executed, call.h, scored.refiner.robot.limits)
    ref = score_proposals(scored.refiner.geometry, qx, call.obst_x, n_fixed=call.h + call.n_fixed,
                          target_pose=obs.target, config=scored.refiner.config, until=call.until)
    assert r1.candidate == ref.best == 2 and r1.certified
    assert r0.candidate == 2  # in order: 0 and 1 fail, 2 certifies
