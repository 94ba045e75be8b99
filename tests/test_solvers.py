"""QP backends: answers against a tight reference solve and their constraints, in-place updates, infeasibility, traps."""

import importlib.util

import numpy as np
import pytest
import scipy.sparse as sp

from hybrid_planner.errors import UnknownNameError
from hybrid_planner.solvers import INF, SOLVER_CHOICES, QPData, make_backend

AVAILABLE = [s for s in SOLVER_CHOICES
             if importlib.util.find_spec(s.split(":")[-1] if s != "qpsolvers:proxqp" else "proxsuite") is not None]


def random_qp(seed, n=30, m=40, n_eq=3):
    """A feasible strictly convex QP: bounds on every variable, random rows, a few equalities."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    P = sp.csc_matrix(M @ M.T / n + 0.1 * np.eye(n))
    q = rng.normal(size=n)
    G = sp.random(m, n, density=0.2, random_state=seed, format="csc") + sp.csc_matrix((np.ones(1), ([0], [0])), (m, n))
    x_feas = rng.uniform(-0.5, 0.5, n)
    g = G @ x_feas
    lo, hi = g - rng.uniform(0.0, 1.0, m), g + rng.uniform(0.0, 1.0, m)
    lo[:n_eq] = hi[:n_eq] = g[:n_eq]
    hi[n_eq:n_eq + 5] = INF  # one-sided rows
    A = sp.vstack([sp.identity(n, format="csc"), G], format="csc")
    l = np.concatenate([np.full(n, -1.0), lo])
    u = np.concatenate([np.full(n, 1.0), hi])
    return QPData(sp.triu(P, format="csc"), q, A, l, u, np.arange(n), np.arange(n)), P


def primal_infeasibility(qp, x):
    """Largest bound violation of ``l <= A x <= u``."""
    Ax = qp.A @ x
    return max(0.0, float(np.max(qp.l - Ax)), float(np.max(Ax - np.minimum(qp.u, 1e20))))


@pytest.mark.parametrize("name", AVAILABLE)
def test_backends_agree_on_random_qps(name):
    ref = make_backend("qpsolvers:clarabel" if "qpsolvers:clarabel" in AVAILABLE else "piqp", tolerance=1e-9)
    for seed in range(3):
        qp, P = random_qp(seed)
        ref.setup(qp)
        xr = ref.solve().x
        b = make_backend(name, tolerance=1e-7)
        b.setup(qp)
        sol = b.solve()
        assert sol.ok, (name, sol.raw_status)
        assert primal_infeasibility(qp, sol.x) < 1e-5
        np.testing.assert_allclose(sol.x, xr, atol=1e-4)
        f = lambda x: 0.5 * x @ (P @ x) + qp.q @ x  # noqa: E731
        assert sol.objective == pytest.approx(f(sol.x), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", ["osqp", "piqp"])
def test_in_place_update_equals_fresh_setup(name):
    qp0, _ = random_qp(0)
    qp1, _ = random_qp(1)
    # same pattern, other values: keep qp0's pattern with qp1-like numbers
    Ax = qp0.A.data * np.random.default_rng(5).uniform(0.5, 1.5, qp0.A.nnz)
    Ax[: qp0.n] = 1.0
    b = make_backend(name, tolerance=1e-8)
    b.setup(qp0)
    b.solve()
    b.update(q=qp1.q, l=qp0.l * 1.1, u=qp0.u * 1.1, Ax=Ax)
    upd = b.solve()
    fresh = make_backend(name, tolerance=1e-8)
    fresh.setup(QPData(qp0.P, qp1.q, sp.csc_matrix((Ax, qp0.A.indices, qp0.A.indptr), qp0.A.shape), qp0.l * 1.1,
                       qp0.u * 1.1, qp0.bound_rows, qp0.bound_vars))
    np.testing.assert_allclose(upd.x, fresh.solve().x, atol=1e-5)
    assert getattr(b, "n_setups", 1) == 1


def test_osqp_update_does_not_touch_caller_arrays():
    qp, _ = random_qp(2)
    b = make_backend("osqp")
    A_before = qp.A.data.copy()
    b.setup(qp)
    Ax = qp.A.data * 1.01
    Ax_copy = Ax.copy()
    l, u, q = qp.l.copy(), qp.u.copy(), qp.q.copy()
    b.update(q=q, l=l, u=u, Ax=Ax)
    b.solve()
    np.testing.assert_array_equal(Ax, Ax_copy)
    np.testing.assert_array_equal(qp.A.data, A_before)
    np.testing.assert_array_equal(l, qp.l)


@pytest.mark.parametrize("name", ["osqp", "piqp"])
def test_infeasible_qp_is_reported(name):
    n = 4
    P = sp.triu(sp.identity(n, format="csc"), format="csc")
    A = sp.vstack([sp.identity(n), sp.csc_matrix(np.ones((1, n)))], format="csc")
    l = np.concatenate([np.full(n, -1.0), [10.0]])  # sum(x) >= 10 with |x| <= 1: infeasible
    u = np.concatenate([np.full(n, 1.0), [INF]])
    b = make_backend(name)
    b.setup(QPData(P, np.zeros(n), A, l, u, np.arange(n), np.arange(n)))
    assert b.solve().status == "infeasible"


def test_osqp_rejects_crossed_bounds_instead_of_solving_stale_data():
    qp, _ = random_qp(3)
    b = make_backend("osqp")
    b.setup(qp)
    assert b.solve().ok
    l = qp.l.copy()
    l[0] = qp.u[0] + 1.0
    b.update(q=qp.q, l=l, u=qp.u, Ax=qp.A.data)
    assert b.solve().status == "infeasible"


def test_unknown_solver_lists_choices():
    with pytest.raises(UnknownNameError, match="qpsolvers:clarabel"):
        make_backend("cplex")
