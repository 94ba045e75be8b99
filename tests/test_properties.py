"""Property-based tests (hypothesis, issue 15) and the typed errors of damaged run files and bad inputs.

(a) The certificate, checked independently of the refinement's geometry: whenever ``certify`` says
    ``collision_free``, a dense check (the sphere model at 50 samples per interval, the robot
    joint-linear, the obstacles moving linearly) finds clearance >= the proven path bound; whenever
    it says ``within_limits``, finite differences computed here are within the limits.
(b) Input validation: random bad inputs to ``Observation.from_parts``, ``refine`` and ``Planner``'s
    settings raise subclasses of ``HybridPlannerError``, never raw exceptions.
"""

import json
import zipfile

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hybrid_planner import Observation, Planner  # noqa: E402
from hybrid_planner.errors import (CapExceededError, FileFormatError, HybridPlannerError,  # noqa: E402
                                   MissingFileError, OutOfRangeError)
from hybrid_planner.robot.limits import DT  # noqa: E402
from hybrid_planner.planner import LinearInterpolationPolicy  # noqa: E402
from hybrid_planner.refine import RefineConfig, certify, refine  # noqa: E402
from hybrid_planner.robot import HOME_Q, load_panda  # noqa: E402
from hybrid_planner.robot.spheres import load_sphere_model  # noqa: E402
from hybrid_planner.robot.sphere_kinematics import sphere_positions  # noqa: E402

ROBOT = load_panda()
SPHERES = load_sphere_model("panda")
CFG = RefineConfig()
LIM = CFG.limits
#: the certificate property (~40 ms an example) and the validation ones (fail fast: ~1 ms an example);
#: derandomized, so a run is repeatable; each test stays well under 20 s on the shared 2-core machine
FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
MANY = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


# ---------------------------------------------------------------------------- (a) the certificate
def dense_clearance(q: np.ndarray, obstacles: np.ndarray, per_interval: int = 50) -> float:
    """Least sphere clearance along the joint-linear path (steps 0..T-1), obstacles moving linearly
    (centres and radii), at ``per_interval`` samples per interval plus the last step."""
    T = q.shape[0]
    a = np.repeat(np.arange(T - 1), per_interval)
    w = np.tile(np.arange(per_interval) / per_interval, T - 1)
    a, w = np.r_[a, T - 2], np.r_[w, 1.0]
    Q = (1 - w[:, None]) * q[a] + w[:, None] * q[a + 1]
    O = (1 - w[:, None, None]) * obstacles[a] + w[:, None, None] * obstacles[a + 1]
    R = sphere_positions(ROBOT, SPHERES, Q, check_limits=False)
    d = np.linalg.norm(R[:, :, None, :3] - O[:, None, :, :3], axis=-1) - R[:, :, None, 3] - O[:, None, :, 3]
    return float(d.min())


def limits_hold(q: np.ndarray) -> bool:
    """Independent finite differences with the rest padding (two copies of the first and the last row),
    as a phase that starts and ends at rest; positions within the limits."""
    qp = np.vstack([q[:1], q[:1], q, q[-1:], q[-1:]])
    v = np.diff(qp, 1, axis=0) / DT
    a = np.diff(qp, 2, axis=0) / DT ** 2
    j = np.diff(qp, 3, axis=0) / DT ** 3
    tol = 1 + 1e-6
    return bool(np.all(np.abs(v) <= LIM.v_max * tol) and np.all(np.abs(a) <= LIM.a_max * tol)
                and np.all(np.abs(j) <= LIM.j_max * tol)
                and np.all(q >= LIM.q_min - 1e-6) and np.all(q <= LIM.q_max + 1e-6))


@st.composite
def small_problems(draw):
    """A random joint trajectory within the position limits (a minimum-jerk move plus a wiggle that
    may break the velocity / acceleration / jerk limits) and random obstacle spheres, each moving
    linearly between random positions at the first and the last step."""
    T = draw(st.integers(3, 7))
    f0 = np.array(draw(st.lists(st.floats(0.1, 0.9), min_size=7, max_size=7)))
    move = np.array(draw(st.lists(st.floats(-0.4, 0.4), min_size=7, max_size=7)))
    wiggle = draw(st.floats(0.0, 0.08))
    phase = draw(st.floats(0.0, 6.3))
    q0 = LIM.q_min + f0 * (LIM.q_max - LIM.q_min)
    tau = np.linspace(0, 1, T)[:, None]
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    q = q0 + s * move + wiggle * np.sin(7 * tau * np.arange(1, 8) + phase)
    q = np.clip(q, LIM.q_min, LIM.q_max)
    n = draw(st.integers(1, 4))
    ends = []
    for _ in range(2):
        c = np.array(draw(st.lists(st.tuples(st.floats(-0.6, 1.0), st.floats(-0.8, 0.8), st.floats(-0.1, 1.2)),
                                   min_size=n, max_size=n)))
        r = np.array(draw(st.lists(st.floats(0.01, 0.2), min_size=n, max_size=n)))
        ends.append(np.c_[c, r])
    obstacles = (1 - tau[:, :, None]) * ends[0][None] + tau[:, :, None] * ends[1][None]
    return q, obstacles


@FAST
@given(small_problems())
def test_certificate_claims_hold_under_an_independent_dense_check(problem):
    q, obstacles = problem
    cert = certify(q, obstacles)
    if cert.collision_free:
        dense = dense_clearance(q, obstacles)
        assert dense >= cert.path_clearance_lb_m - 1e-9, (dense, cert.path_clearance_lb_m)
        assert dense >= CFG.path_margin_m - 1e-9
    if cert.within_limits:
        assert limits_hold(q)
    assert cert.certified == (cert.collision_free and cert.within_limits)


def test_the_property_sees_both_verdicts():
    """The strategy is not vacuous: it produces clear and colliding, lawful and unlawful trajectories."""
    seen = set()

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(small_problems())
    def collect(problem):
        c = certify(*problem)
        seen.add((c.collision_free, c.within_limits))

    collect()
    assert {True, False} <= {k[0] for k in seen} and {True, False} <= {k[1] for k in seen}


# ---------------------------------------------------------------------------- (b) input validation
def base_parts():
    g = sphere_positions(ROBOT, SPHERES, HOME_Q)
    g[:, 0] = 1.0 - g[:, 0]
    return {"joints": HOME_Q.copy(), "target": ROBOT.ee_pose(HOME_Q), "ghost_spheres": g}


#: values that are wrong for an array argument (NaN, inf, complex, wrong shapes, wrong types)
def bad_arrays(shape):
    good = np.zeros(shape)
    nan, inf, cplx = good.copy(), good.copy(), good.astype(complex)
    nan.flat[0] = np.nan
    inf.flat[-1] = np.inf
    cplx.flat[0] = 1j
    return st.sampled_from([nan, inf, cplx, good[..., :-1], good[None, None], np.zeros(0), "joints", None, object(),
                            [[1, 2], [3]]])


SCALARS = st.sampled_from([np.nan, np.inf, -np.inf, -1, 0, 2 ** 70, -2 ** 70, 1.5, True, "3", 1j, None, [1], object()])


@MANY
@given(field=st.sampled_from(["joints", "target", "ghost_spheres", "t", "velocity", "ghost_future", "other_plan"]),
       data=st.data())
def test_observation_from_parts_raises_only_typed_errors(field, data):
    kw = base_parts()
    if field in ("joints", "target", "ghost_spheres"):
        kw[field] = data.draw(bad_arrays(np.shape(kw[field])) | st.just(_negative_radius(kw["ghost_spheres"]))
                              if field == "ghost_spheres" else bad_arrays(np.shape(kw[field])))
    elif field == "t":
        kw["t"] = data.draw(SCALARS | st.integers(-5, 60))
    elif field == "velocity":
        kw["velocity"] = data.draw(bad_arrays((7,)))
    else:
        kw[field] = data.draw(bad_arrays((34, 61, 4)))
    try:
        Observation.from_parts(**kw)
    except HybridPlannerError:
        pass
    # anything else (TypeError, IndexError, ValueError that is not ours) fails the test


def _negative_radius(g):
    g = np.array(g, copy=True)
    g[5, 3] = -0.02
    return g


def test_ghost_radii_must_not_be_negative_or_nan():
    for bad in (-0.02, np.nan):
        kw = base_parts()
        kw["ghost_spheres"][5, 3] = bad
        with pytest.raises(HybridPlannerError, match="ghost_spheres"):
            Observation.from_parts(**kw)
    obs = Observation.from_parts(**base_parts())
    g = np.array(obs.ghost_spheres, copy=True)
    g[0, 7, 3] = -1e-3
    with pytest.raises(OutOfRangeError, match="ghost_spheres.*>= 0"):  # the dataclass itself checks
        Observation(0, obs.joints, obs.ee_pose, obs.target, g, obs.panda_spheres)


def _easy_problem():
    from hybrid_planner.refinement.crafted import crafted_problem

    p = crafted_problem(1)
    far = p.obstacles.copy()
    far[..., 0] += 2.0  # the other arm 2 m further away: certified as proposed, so valid calls are quick
    return p.proposal, far, p.target_pose


EASY = _easy_problem()


@MANY
@given(field=st.sampled_from(["proposal", "obstacles", "q_executed", "target_pose", "goal_q", "deadline",
                              "collision_horizon", "negative_radius", "too_many_obstacles", "out_of_limits"]),
       data=st.data())
def test_refine_raises_only_typed_errors(field, data):
    prop, obs, tp = EASY
    kw = {"target_pose": tp}
    if field == "proposal":
        prop = data.draw(bad_arrays(prop.shape))
    elif field == "obstacles":
        obs = data.draw(bad_arrays(obs.shape))
    elif field in ("q_executed", "goal_q"):
        kw[field] = data.draw(bad_arrays((3, 7) if field == "q_executed" else (7,)))
    elif field == "target_pose":
        kw[field] = data.draw(bad_arrays((7,)) | st.just(np.array([0.3, 0, 0.4, 2.0, 0, 0, 0])))
    elif field in ("deadline", "collision_horizon"):
        kw[field] = data.draw(SCALARS | st.integers(-100, 100))
    elif field == "negative_radius":
        obs = obs.copy()
        obs[3, 2, 3] = -data.draw(st.floats(1e-6, 1.0))
    elif field == "too_many_obstacles":
        obs = np.zeros((34, data.draw(st.integers(2049, 2100)), 4))
    else:
        prop = prop.copy()
        prop[data.draw(st.integers(0, 33)), data.draw(st.integers(0, 6))] = data.draw(st.sampled_from([-7.0, 7.0]))
    try:
        refine(prop, obs, **kw)
    except HybridPlannerError:
        pass


#: every Planner setting with values that are wrong for it (and a few that may be right: then it must
#: construct); forecast="static" keeps construction cheap (no motion library)
PLANNER_SETTINGS = ["n_samples", "seed", "target_mode", "hold_steps", "history_steps", "deadline_s",
                    "reachable_steps", "horizon_steps", "torch_threads", "static_obstacles", "forecast",
                    "forecast_kwargs", "refine", "policy"]


@MANY
@given(field=st.sampled_from(PLANNER_SETTINGS), data=st.data())
def test_planner_settings_raise_only_typed_errors(field, data):
    kw = {"policy": LinearInterpolationPolicy(), "forecast": "static"}
    if field == "static_obstacles":
        value = data.draw(bad_arrays((5, 4)) | st.just(np.array([[0.5, 0.0, 0.5, -0.1]])))
    elif field == "forecast_kwargs":
        value = data.draw(st.sampled_from([{"nope": 1}, [1], "x", {"decay": np.nan}, 3]))
    elif field in ("forecast", "target_mode", "policy", "refine"):
        value = data.draw(SCALARS | st.sampled_from(["nope", "", "library ", 0.0]))
    else:
        value = data.draw(SCALARS | st.integers(-3, 10 ** 7) | st.floats(allow_nan=True, allow_infinity=True))
    kw[field] = value
    try:
        Planner(**kw)
    except HybridPlannerError:
        pass


def test_n_samples_is_capped_with_the_typed_error():
    from hybrid_planner.policies.config import MAX_SAMPLES

    assert Planner(policy=LinearInterpolationPolicy(), forecast="static", n_samples=MAX_SAMPLES).n_samples == MAX_SAMPLES
    with pytest.raises(CapExceededError, match="MAX_SAMPLES") as e:
        Planner(policy=LinearInterpolationPolicy(), forecast="static", n_samples=MAX_SAMPLES + 1)
    assert e.value.field == "n_samples" and e.value.limit == MAX_SAMPLES


# ---------------------------------------------------------------------------- damaged run files
@pytest.fixture()
def run_file(tmp_path):
    from hybrid_planner.evaluation import EvalConfig, save_run
    from hybrid_planner.evaluation.run import RunResult

    arrays = {"episode_ids": np.array([3], dtype=np.int64), "q": np.tile(HOME_Q, (1, 3, 34, 1)),
              "targets": np.tile(ROBOT.ee_pose(HOME_Q), (1, 3, 1))}
    res = RunResult("tiny", "linear", False, None, EvalConfig(), {"name": "tiny"}, [{"episode": 3}], arrays)
    return save_run(res, tmp_path)


def _damage(js, npz, how):
    meta = json.loads(js.read_text())
    if how == "not_json":
        js.write_text('{"format": "hybrid_planner.evaluation.run/1", "name": ')
    elif how == "json_list":
        js.write_text("[1, 2, 3]")
    elif how == "foreign":
        js.write_text(json.dumps({"format": "something/else", "name": "x"}))
    elif how.startswith("drop:"):
        meta.pop(how[5:])
        js.write_text(json.dumps(meta))
    elif how == "wrong_type":
        meta["episodes"] = "many"
        js.write_text(json.dumps(meta))
    elif how == "bad_config":
        meta["config"] = {"no_such_setting": 1}
        js.write_text(json.dumps(meta))
    elif how == "escape":
        meta["arrays"] = "../elsewhere.npz"
        js.write_text(json.dumps(meta))
    elif how == "npz_missing":
        npz.unlink()
    elif how == "npz_truncated":
        npz.write_bytes(npz.read_bytes()[:100])
    elif how == "npz_text":
        npz.write_text("not a zip archive")
    elif how == "npz_foreign":
        np.savez(npz, something=np.zeros(3))
    elif how == "npz_bad_member":
        with zipfile.ZipFile(npz, "w") as z:
            z.writestr("q.npy", b"\x93NUMPY garbage")
    elif how == "npz_shapes":
        np.savez(npz, episode_ids=np.array([1, 2]), q=np.zeros((1, 3, 34, 7)), targets=np.zeros((1, 3, 7)))
    else:
        raise AssertionError(how)


DAMAGES = ["not_json", "json_list", "foreign", "drop:episodes", "drop:config", "drop:arrays", "drop:summary",
           "wrong_type", "bad_config", "escape", "npz_missing", "npz_truncated", "npz_text", "npz_foreign",
           "npz_bad_member", "npz_shapes"]


@pytest.mark.parametrize("how", DAMAGES)
def test_damaged_run_files_raise_file_format_errors_naming_the_file(run_file, how, capsys):
    from hybrid_planner.cli import main
    from hybrid_planner.evaluation import load_run

    js, npz = run_file
    assert load_run(js).arrays["q"].shape == (1, 3, 34, 7)  # intact, it loads
    _damage(js, npz, how)
    with pytest.raises(FileFormatError) as e:
        load_run(js)
    assert str(js) in str(e.value) or str(npz) in str(e.value)
    assert e.value.field == "run"
    if how == "npz_missing":
        assert isinstance(e.value, MissingFileError)
    capsys.readouterr()
    assert main(["viz", "--run", str(js), "--html", str(js.parent / "out.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hybrid-planner viz: error: run:") and "\n" not in err


def test_a_missing_run_file_is_a_missing_file_error(tmp_path, capsys):
    from hybrid_planner.cli import main
    from hybrid_planner.evaluation import load_run

    with pytest.raises(MissingFileError, match="no such run file"):
        load_run(tmp_path / "nothing.json")
    assert main(["viz", "--run", str(tmp_path / "nothing.json")]) == 2
    assert "\n" not in capsys.readouterr().err.strip()
