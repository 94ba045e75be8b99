"""The policy interface and the one observation type (#16 item 3): ``Policy.sample`` returns a
``Proposal`` carrying its own timings, ``uses_torch`` picks the generator, a plain ndarray still
works and anything else is a typed error; the executor builds one validated ``Observation`` per call
and the adapter hands it to the Planner as it is; the evaluation's name tuples come from their owners."""

import numpy as np
import pytest

from hybrid_planner import Observation, Planner, Policy, Proposal
from hybrid_planner.errors import InputError, OutOfRangeError, ShapeError
from hybrid_planner.robot.mesh_distance import apply_placement_spheres
from hybrid_planner.planner import DEFAULT_POLICY, POLICY_NAMES, LinearInterpolationPolicy
from hybrid_planner.policy_api import as_proposal, make_generator, policy_uses_torch
from hybrid_planner.robot import HOME_Q, load_panda
from hybrid_planner.robot.spheres import load_sphere_model
from hybrid_planner.robot.sphere_kinematics import sphere_positions

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")


def home_observation() -> Observation:
    """The arm at home, the other Panda at home 1 m away (mirrored), a target at the home pose."""
    ghost = apply_placement_spheres(sphere_positions(ROBOT, SPHERES, HOME_Q, check_limits=False), "mirror_x", 1.0)
    return Observation.from_parts(joints=HOME_Q[None], target=ROBOT.ee_pose(HOME_Q), ghost_spheres=ghost)


class Returns:
    """A policy that returns ``value(history, n)`` and records the generators it was given."""

    def __init__(self, value, uses_torch=None):
        self.value, self.generators = value, []
        if uses_torch is not None:
            self.uses_torch = uses_torch

    def sample(self, history, n, generator):
        self.generators.append(generator)
        return self.value(history, n)


def still(history, n):
    """(n, 34, 7) rad: stay at the current joints."""
    return np.repeat(np.repeat(history[:1, :7], 34, axis=0)[None], n, axis=0)


def quick(policy, **kw) -> Planner:
    return Planner(policy=policy, refine=False, forecast="static", deadline_s=None, reachable_steps=0, **kw)


# ---------------------------------------------------------------------------- Proposal
def test_the_baseline_returns_a_proposal_with_its_own_timings():
    pol = LinearInterpolationPolicy()
    assert isinstance(pol, Policy) and pol.uses_torch is False and pol.name == POLICY_NAMES[0] == DEFAULT_POLICY
    out = pol.sample(home_observation().history, 3)
    assert type(out) is Proposal and out.joints.shape == (3, 34, 7)
    assert out.ik_time_s > 0 and out.sample_time_s >= 0
    assert out.extras["ik"].success and np.allclose(out.joints[0, -1], out.extras["ik"].q)
    with pytest.raises(TypeError):
        out.extras["ik"] = None  # read-only


def test_proposal_timings_are_checked():
    q = np.zeros((1, 34, 7))
    assert Proposal(q).sample_time_s is None and Proposal(q).ik_time_s is None
    with pytest.raises(OutOfRangeError, match="sample_time_s"):
        Proposal(q, sample_time_s=-1.0)
    with pytest.raises(OutOfRangeError, match="ik_time_s"):
        Proposal(q, ik_time_s=float("nan"))
    with pytest.raises(InputError, match="extras"):
        Proposal(q, extras=[1])


def test_the_planner_reads_the_proposals_timings():
    res = quick(Returns(lambda h, n: Proposal(still(h, n), sample_time_s=0.125, ik_time_s=0.0625))).plan(
        home_observation())
    assert res.timings["diffusion_s"] == 0.125 and res.timings["ik_s"] == 0.0625


def test_a_plain_ndarray_still_works_with_unknown_timings():
    obs = home_observation()
    res = quick(Returns(still)).plan(obs)
    assert res.q.shape == (34, 7) and np.allclose(res.q, HOME_Q)
    assert res.timings["ik_s"] == 0.0 and res.timings["diffusion_s"] >= 0.0
    one = as_proposal(still(obs.history, 1)[0])  # (34, 7): one trajectory
    assert one.sample_time_s is None and quick(Returns(lambda h, n: still(h, 1)[0])).plan(obs).q.shape == (34, 7)


@pytest.mark.parametrize("value", [lambda h, n: still(h, n).tolist(), lambda h, n: {"joints": still(h, n)},
                                   lambda h, n: None])
def test_anything_else_is_a_typed_error_naming_policy_sample(value):
    with pytest.raises(InputError, match=r"^policy\.sample: returned a") as ei:
        quick(Returns(value)).plan(home_observation())
    assert ei.value.field == "policy.sample"


def test_a_wrong_shape_is_a_shape_error_naming_policy_sample():
    with pytest.raises(ShapeError, match=r"policy\.sample.*\(n, 34, 7\)"):
        quick(Returns(lambda h, n: Proposal(np.zeros((n, 33, 7))))).plan(home_observation())


# ---------------------------------------------------------------------------- the generator
def test_uses_torch_decides_the_generator_not_the_module():
    numpy_pol = Returns(still)  # no uses_torch: False
    type(numpy_pol).__module__ = "hybrid_planner.policies.mine"  # the module no longer counts
    try:
        quick(numpy_pol, seed=7).plan(home_observation())
    finally:
        type(numpy_pol).__module__ = __name__
    g = numpy_pol.generators[-1]
    assert isinstance(g, np.random.Generator)
    assert g.random() == np.random.default_rng(7).random()


def test_a_torch_policy_gets_the_seeded_torch_generator():
    torch = pytest.importorskip("torch")
    from hybrid_planner.policies.policy import DiffusionPolicy, Proposals

    assert DiffusionPolicy.uses_torch is True and issubclass(Proposals, Proposal)
    pol = Returns(still, uses_torch=True)
    assert isinstance(pol, Policy) and policy_uses_torch(pol)
    quick(pol, seed=11).plan(home_observation())
    g = pol.generators[-1]
    assert isinstance(g, torch.Generator)
    # the generator the diffusion policies got before (their own make_generator): the same draws
    assert torch.equal(torch.randn(5, generator=g), torch.randn(5, generator=DiffusionPolicy.make_generator(11)))


def test_a_bad_uses_torch_fails_at_construction():
    with pytest.raises(InputError, match=r"policy\.uses_torch"):
        quick(Returns(still, uses_torch="yes"))
    assert isinstance(make_generator(Returns(still), 3), np.random.Generator)


def test_an_object_with_only_sample_is_a_policy_for_the_planner_but_not_the_protocol():
    pol = Returns(still)
    assert not isinstance(pol, Policy) and not policy_uses_torch(pol)
    assert quick(pol).plan(home_observation()).q.shape == (34, 7)


# ---------------------------------------------------------------------------- one observation
class _Recording:
    """A Planner stand-in: records the observations it gets and the resets, plans to hold still."""

    def __init__(self):
        self.seen, self.resets = [], 0

    def reset(self):
        self.resets += 1

    def plan(self, obs):
        from hybrid_planner.evaluation import SimplePlan

        self.seen.append(obs)
        return SimplePlan(q=np.vstack([obs.joints, np.repeat(obs.joints[-1:], 34 - obs.joints.shape[0], axis=0)]))


def test_the_adapter_passes_the_observation_as_it_is_and_resets_plainly():
    from hybrid_planner.evaluation import ExecutorObservation, PlannerAdapter

    inner = _Recording()
    adapter = PlannerAdapter(inner, name="x", refine=False, forecast=None)
    obs = home_observation()
    ex_obs = ExecutorObservation(t=obs.t, joints=obs.joints, ee_pose=obs.ee_pose, target=obs.target,
                                 ghost_spheres=obs.ghost_spheres, panda_spheres=obs.panda_spheres,
                                 velocity=np.zeros(7), phase=1, episode_id=5, dt=0.1)
    assert isinstance(ex_obs, Observation) and ex_obs.phase == 1 and ex_obs.history.shape == (34, 509)
    adapter.plan(ex_obs)
    assert inner.seen[-1] is ex_obs  # no copy field by field
    adapter.begin_phase(None, 0)
    assert inner.resets == 1
    with pytest.raises(InputError, match="reset"):
        PlannerAdapter(type("NoReset", (), {"plan": lambda self, o: None})(), "x", False, None)
    with pytest.raises(OutOfRangeError, match="phase"):
        ExecutorObservation(t=0, joints=obs.joints, ee_pose=obs.ee_pose, target=obs.target,
                            ghost_spheres=obs.ghost_spheres, panda_spheres=obs.panda_spheres, phase=3,
                            episode_id=5, dt=0.1)


def test_the_executor_validates_each_observation_once_and_a_bad_one_is_an_error_call(monkeypatch):
    import hybrid_planner.observation as observation
    from hybrid_planner.evaluation import EvalConfig, Executor, ExecutorObservation, PlannerAdapter
    from hybrid_planner.evaluation.episodes import load_episode_set

    checks = []
    real = observation._check_consistent
    monkeypatch.setattr(observation, "_check_consistent", lambda q, ee: (checks.append(q.shape), real(q, ee))[1])
    ep = load_episode_set("test", 1)[0][0]
    inner = _Recording()
    with Executor(EvalConfig(mesh_check=False)) as ex:
        rec = ex.run_episode(PlannerAdapter(inner, "x", False, None), ep)
        calls = [c for p in rec.phases for c in p.plans]
        assert len(calls) == len(inner.seen) == len(checks) == 15 and inner.resets == 3
        assert all(type(o) is ExecutorObservation for o in inner.seen) and not any(c.error for c in calls)
        # an observation that fails its validation is recorded like a planner's error; the arm holds
        parts = dict(t=0, phase=0, episode_id=0, joints=HOME_Q[None], velocity=np.zeros(7),
                     ee_pose=ROBOT.ee_pose(HOME_Q)[None], target=np.array([0.5, 0, 0.3, 2.0, 0, 0, 0]),
                     ghost_spheres=inner.seen[0].ghost_spheres[:1], panda_spheres=inner.seen[0].panda_spheres[:1],
                     dt=0.1)
        call = ex._plan(inner, parts, 34)
    assert call.status == "error" and "target" in call.error and np.allclose(call.q, HOME_Q)


# ---------------------------------------------------------------------------- names from their owners
def test_the_evaluations_names_come_from_their_owners():
    from hybrid_planner.evaluation.planners import FORECASTS, MODEL_CHOICES, MODELS
    from hybrid_planner.forecast import PLANNER_FORECASTS
    from hybrid_planner.policies import MODEL_NAMES

    assert MODELS == MODEL_NAMES and MODEL_CHOICES == ("expert",) + POLICY_NAMES
    assert POLICY_NAMES == ("linear",) + MODEL_NAMES
    assert FORECASTS == tuple(f for f in PLANNER_FORECASTS if f != "committed")
