"""The observation: what the planner sees (:class:`Observation`), and its 509-dim step vector and
34-step masked history (the table the policies read).

Step layout (design.md)::

    joints (7 rad) | ee_pose (7) | target (7) | ghost_spheres (61 x 4) | panda_spheres (61 x 4)

The history for step ``t`` of a phase is a (34, 509) array whose rows ``0..t`` hold what
has been executed and seen; rows after ``t`` are zero except the target pose, which is
known from the start (:func:`make_history`; :func:`split_history` gives its parts back as
:class:`HistoryParts`).

:class:`Observation` is the one observation type of the package: the planner's input
(``hybrid_planner.planner.Observation``, ``from hybrid_planner import Observation``, the same class),
validated once when it is built, and the base of the evaluation's
:class:`~hybrid_planner.evaluation.executor.ExecutorObservation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_array, check_int_in
from .columns import COLLISION_AVOIDANCE_TABLE, N_SPHERES, TableLayout
from .errors import InputError, NonFiniteError, OutOfRangeError, ShapeError
from .robot.limits import DATASHEET_LIMITS, N_JOINTS, STEPS_PER_PHASE, JointLimits
from .robot.pose import validate_pose

if TYPE_CHECKING:
    from .robot import RobotModel
    from .robot.spheres import SphereModel

__all__ = [
    "Observation",
    "EE_POSE_TOL_M",
    "EE_POSE_TOL_RAD",
    "OBS_LAYOUT",
    "OBS_DIM",
    "HISTORY_SHAPE",
    "HistoryParts",
    "pack_step",
    "unpack_step",
    "make_history",
    "split_history",
    "history_mask",
    "describe_column",
    "check_joints",
    "state_parts",
]

#: Named parts of one observation step, in order.
OBS_LAYOUT = TableLayout(
    "observation_step",
    (("joints", N_JOINTS), ("ee_pose", 7), ("target", 7), ("ghost_spheres", 4 * N_SPHERES), ("panda_spheres", 4 * N_SPHERES)),
)
#: Width of one step (509).
OBS_DIM: int = OBS_LAYOUT.n_columns
#: Shape of one masked history (34, 509).
HISTORY_SHAPE = (STEPS_PER_PHASE, OBS_DIM)

_SLICES = OBS_LAYOUT.slices


def pack_step(joints: ArrayLike, ee_pose: ArrayLike, target: ArrayLike, ghost_spheres: ArrayLike,
              panda_spheres: ArrayLike) -> np.ndarray:
    """One observation step (509,) from its named parts.

    Args:
        joints: (7,) rad.
        ee_pose: (7,) end-effector pose (x, y, z, w, i, j, k), unit quaternion.
        target: (7,) target pose.
        ghost_spheres: (61, 4) world spheres of the other robot (x, y, z, r) m.
        panda_spheres: (61, 4) world spheres of the actuated Panda.
    """
    return _pack(
        as_array("joints", joints, (N_JOINTS,)),
        validate_pose("ee_pose", ee_pose),
        validate_pose("target", target),
        as_array("ghost_spheres", ghost_spheres, (N_SPHERES, 4)),
        as_array("panda_spheres", panda_spheres, (N_SPHERES, 4)),
    )


def _pack(joints: np.ndarray, ee_pose: np.ndarray, target: np.ndarray, ghost: np.ndarray,
          panda: np.ndarray) -> np.ndarray:
    lead = np.broadcast_shapes(joints.shape[:-1], ee_pose.shape[:-1], target.shape[:-1], ghost.shape[:-2], panda.shape[:-2])
    out = np.empty(lead + (OBS_DIM,))
    out[..., _SLICES["joints"]] = joints
    out[..., _SLICES["ee_pose"]] = ee_pose
    out[..., _SLICES["target"]] = target
    out[..., _SLICES["ghost_spheres"]] = ghost.reshape(ghost.shape[:-2] + (4 * N_SPHERES,))
    out[..., _SLICES["panda_spheres"]] = panda.reshape(panda.shape[:-2] + (4 * N_SPHERES,))
    return out


def unpack_step(step: ArrayLike) -> MappingProxyType[str, np.ndarray]:
    """Split (..., 509) step vectors into named parts; spheres come back as (..., 61, 4)."""
    arr = as_array("step", step)
    if arr.shape[-1:] != (OBS_DIM,):
        raise ShapeError("step", f"last dimension must be {OBS_DIM}, got shape {arr.shape}")
    out = {k: arr[..., s] for k, s in _SLICES.items()}
    for k in ("ghost_spheres", "panda_spheres"):
        out[k] = out[k].reshape(arr.shape[:-1] + (N_SPHERES, 4))
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class _SeenSteps:
    """The arrays every view of a phase's seen steps holds (rows ``0..t``; see the subclasses)."""

    t: int
    joints: np.ndarray
    ee_pose: np.ndarray
    target: np.ndarray
    ghost_spheres: np.ndarray
    panda_spheres: np.ndarray


@dataclass(frozen=True)
class HistoryParts(_SeenSteps):
    """The seen part of a phase, split back from a masked history (:func:`split_history`): the
    table's column groups as arrays, unvalidated beyond the table's form. Not an observation — no
    side information (``ghost_before``, ``other_plan``, ...), no consistency checks; an
    :class:`Observation` is built from these parts and validates them.

    Attributes:
        t: current step index (0..33): rows 0..t were seen.
        joints: (t+1, 7) rad.  ee_pose: (t+1, 7).  target: (7,).
        ghost_spheres, panda_spheres: (t+1, 61, 4) m.
    """


def make_history(t: int, joints: ArrayLike, ee_pose: ArrayLike, target: ArrayLike, ghost_spheres: ArrayLike,
                 panda_spheres: ArrayLike) -> np.ndarray:
    """The (34, 509) masked history at step ``t`` of a phase.

    Args:
        t: current step, 0..33.
        joints: (t+1, 7) rad executed so far (row ``t`` = now).
        ee_pose: (t+1, 7) poses.
        target: (7,) the phase's target pose.
        ghost_spheres: (t+1, 61, 4) m, the other robot as seen.
        panda_spheres: (t+1, 61, 4) m.
    """
    check_int_in("t", t, 0, STEPS_PER_PHASE - 1, note=" (a step)", verb="must be")
    n = int(t) + 1
    q = as_array("joints", joints, (n, N_JOINTS))
    ee = validate_pose("ee_pose", ee_pose, batch=True)
    if ee.shape[0] != n:
        raise ShapeError("ee_pose", f"expected shape ({n}, 7) for t = {t}, got {ee.shape}")
    tgt = validate_pose("target", target)
    ghost = as_array("ghost_spheres", ghost_spheres, (n, N_SPHERES, 4))
    panda = as_array("panda_spheres", panda_spheres, (n, N_SPHERES, 4))
    hist = np.zeros(HISTORY_SHAPE)
    hist[:n] = _pack(q, ee, np.broadcast_to(tgt, (n, 7)), ghost, panda)
    hist[n:, _SLICES["target"]] = tgt
    return hist


def history_mask(t: int) -> np.ndarray:
    """(34, 509) bool: True where the history at step ``t`` carries data (seen rows; target everywhere)."""
    if not 0 <= int(t) < STEPS_PER_PHASE:
        raise OutOfRangeError("t", f"must be in [0, {STEPS_PER_PHASE - 1}], got {t}")
    mask = np.zeros(HISTORY_SHAPE, dtype=bool)
    mask[: int(t) + 1] = True
    mask[:, _SLICES["target"]] = True
    return mask


def split_history(history: ArrayLike) -> HistoryParts:
    """Split a (34, 509) masked history back into its parts; ``t`` is the last seen row.

    A seen row always has a unit end-effector quaternion, an unseen row has zeros there,
    which is how ``t`` is recovered. Raises if the history is not of that form.
    """
    h = as_array("history", history, HISTORY_SHAPE, finite=False)
    _check_finite_parts("history", h)
    ee_q = h[:, _SLICES["ee_pose"]][:, 3:7]
    seen = np.linalg.norm(ee_q, axis=1) > 0.5
    if not seen[0]:
        raise ShapeError("history", "row 0 is empty: a history always holds at least the current step")
    t = int(np.flatnonzero(seen)[-1])
    if not np.all(seen[: t + 1]):
        raise ShapeError("history", f"seen rows must be contiguous from 0; row {int(np.flatnonzero(~seen[:t + 1])[0])} is empty")
    rest = np.delete(h[t + 1:], np.r_[_SLICES["target"]], axis=1)
    if rest.size and np.any(rest != 0):
        raise ShapeError("history", f"rows after t = {t} must be zero except the target")
    target = h[0, _SLICES["target"]]
    if not np.allclose(h[:, _SLICES["target"]], target):
        raise ShapeError("history", "the target pose must be the same in every row")
    parts = unpack_step(h[: t + 1])
    return HistoryParts(t=t, joints=parts["joints"].copy(), ee_pose=parts["ee_pose"].copy(), target=target.copy(),
                        ghost_spheres=parts["ghost_spheres"].copy(), panda_spheres=parts["panda_spheres"].copy())


_XYZR = ("x", "y", "z", "r")
_POSE = ("x", "y", "z", "w", "i", "j", "k")


def describe_column(col: int) -> str:
    """Which part of a 509-dim step column ``col`` is, in words (e.g. ``"ghost_spheres (sphere 19, z)"``)."""
    for part, sl in _SLICES.items():
        if sl.start <= col < sl.stop:
            k = col - sl.start
            if part == "joints":
                return f"joints (joint {k + 1})"
            if part in ("ee_pose", "target"):
                return f"{part} ({_POSE[k]})"
            return f"{part} (sphere {k // 4}, {_XYZR[k % 4]})"
    raise OutOfRangeError("col", f"must be in [0, {OBS_DIM - 1}], got {col}")


def _check_finite_parts(name: str, h: np.ndarray) -> None:
    """Raise :class:`NonFiniteError` naming the part (joints, target, ghost spheres, ...) of the first
    NaN or inf of a (34, 509) history, not a raw index."""
    bad = ~np.isfinite(h)
    if not bad.any():
        return
    parts = [part for part, sl in _SLICES.items() if bad[:, sl].any()]
    row, col = (int(i) for i in np.argwhere(bad)[0])
    raise NonFiniteError(name, f"contains NaN or inf in {', '.join(parts)}; the first at step {row}: "
                               f"{describe_column(col)}")


def check_joints(name: str, q: ArrayLike, *, limits: JointLimits = DATASHEET_LIMITS,
                 shape: Sequence[int | None] = (None, N_JOINTS), what: str = "joints", tol: float = 1e-9) -> np.ndarray:
    """Validate joint states: the right shape, finite, within the Panda's position limits.

    Errors (:class:`~hybrid_planner.errors.ShapeError`, :class:`~hybrid_planner.errors.NonFiniteError`,
    :class:`~hybrid_planner.errors.OutOfRangeError`) name the field ``name``, the part ``what``, the
    joint and the step, e.g. ``other_q: joint 4 = 0.5000 rad at step 0 is outside [-3.0718, -0.0698]
    rad (the Panda's position limits)``.

    Args:
        name: the public field (``"q"``, ``"other_q"``, ``"history"``, ...).
        q: the joints, rad.
        limits: the position limits (default the datasheet's, which the planner enforces too).
        shape: the expected shape (``None`` entries match any length).
        what: the part, in words, for the messages.
        tol: rad allowed beyond a limit (the refinement's own check uses the same).
    """
    arr = as_array(name, q, finite=False)
    want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ShapeError(name, f"expected {what} of shape {want} rad, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f" at step {idx[0]}" if arr.ndim == 2 else ""
        raise NonFiniteError(name, f"{what}: joint {idx[-1] + 1} is {arr[idx]}{where}; joints must be finite rad")
    out = (arr < limits.q_min - tol) | (arr > limits.q_max + tol)
    if out.any():
        idx = tuple(int(i) for i in np.argwhere(out)[0])
        j = idx[-1]
        where = f" at step {idx[0]}" if arr.ndim == 2 else ""
        raise OutOfRangeError(name, f"{what}: joint {j + 1} = {arr[idx]:.4f} rad{where} is outside "
                                    f"[{limits.q_min[j]:.4f}, {limits.q_max[j]:.4f}] rad (the Panda's position limits)")
    return arr


def state_parts(q: ArrayLike, target_pose: ArrayLike, other_q: ArrayLike, *, placement: str | ArrayLike = "mirror_x",
                x_offset: float = 1.0, other_history: ArrayLike | None = None, q_history: ArrayLike | None = None,
                other_plan_q: ArrayLike | None = None, velocity: ArrayLike | None = None,
                robot: RobotModel | None = None, spheres: SphereModel | None = None) -> dict[str, Any]:
    """The keyword arguments of an :class:`Observation` built from joint states
    (what :meth:`Observation.from_state` uses; see there).

    The other arm is a Panda like ours: its spheres are the shipped sphere model at ``other_q`` (our FK),
    mapped to where it stands by :func:`~hybrid_planner.robot.mesh_distance.apply_placement_spheres` — the
    same construction as the datasets' and the evaluation's ghost.
    """
    from .robot import load_panda
    from .robot.mesh_distance import apply_placement_spheres, placement_matrix
    from .robot.sphere_kinematics import sphere_positions
    from .robot.spheres import load_sphere_model

    robot = load_panda() if robot is None else robot
    model = load_sphere_model("panda") if spheres is None else spheres
    lim = robot.limits
    Q = _joint_rows("q", q, "(7,) rad now, or (t+1, 7) executed this phase")
    n = Q.shape[0]
    if n > STEPS_PER_PHASE:
        raise ShapeError("q", f"at most {STEPS_PER_PHASE} rows (one phase), got {n}")
    Q = check_joints("q", Q, limits=lim)
    target = validate_pose("target_pose", target_pose)
    OQ = _joint_rows("other_q", other_q, f"(7,) rad, or ({n}, 7): one row per row of q")
    if OQ.shape[0] != n:
        raise ShapeError("other_q", f"expected one row per row of q: ({n}, 7) rad, got {np.shape(other_q)}")
    OQ = check_joints("other_q", OQ, limits=lim, what="the other arm's joints")
    M = placement_matrix(placement, x_offset)

    def other_spheres(joints: np.ndarray) -> np.ndarray:
        return apply_placement_spheres(sphere_positions(robot, model, joints, check_limits=False), M)

    out = dict(t=n - 1, joints=Q, ee_pose=robot.ee_pose(Q), target=target, ghost_spheres=other_spheres(OQ),
               panda_spheres=sphere_positions(robot, model, Q, check_limits=False), velocity=velocity)
    if other_history is not None:
        H = check_joints("other_history", other_history, limits=lim, what="the other arm's joints")
        out["ghost_before"] = other_spheres(H) if H.shape[0] else np.zeros((0,) + out["ghost_spheres"].shape[1:])
    if q_history is not None:
        out["joints_before"] = check_joints("q_history", q_history, limits=lim)
    if other_plan_q is not None:
        P = check_joints("other_plan_q", other_plan_q, limits=lim, what="the other arm's committed plan")
        if P.shape[0] < STEPS_PER_PHASE:
            raise ShapeError("other_plan_q", f"expected (34 + a, 7) joints with at least {STEPS_PER_PHASE} rows "
                                             f"(the phase, then a >= 0 after it), got {P.shape}")
        out["other_plan"] = other_spheres(P)
    return out


def _joint_rows(name: str, value: ArrayLike, allowed: str) -> np.ndarray:
    """``value`` as (n, 7) rows (a (7,) vector is one row); a wrong shape raises naming ``allowed``."""
    arr = as_array(name, value, finite=False)
    if arr.ndim not in (1, 2) or arr.shape[-1] != N_JOINTS or arr.shape[0] == 0:
        raise ShapeError(name, f"expected {allowed}, got shape {arr.shape}")
    return arr[None] if arr.ndim == 1 else arr


# ============================================================================ the planner's observation
#: How far ``Observation.ee_pose`` may be from the forward kinematics of its joints (m; rad): the
#: datasets store float32, whose rounding is far below.
EE_POSE_TOL_M, EE_POSE_TOL_RAD = 1e-4, 1e-3


def _check_consistent(joints: np.ndarray, ee_pose: np.ndarray) -> None:
    """Joints within the Panda's position limits and the end-effector poses their forward kinematics."""
    from .robot import load_panda

    check_joints("joints", joints)
    robot = load_panda()
    fk = robot.ee_pose(joints, check_limits=False)
    dp = np.linalg.norm(fk[:, :3] - ee_pose[:, :3], axis=1)
    # the rotation between two unit quaternions, robust to float32 rounding (and to q ~ -q): for small
    # angles 2 * min |q1 -+ q2| (an arccos of the dot product would turn 1e-7 of rounding into 1e-3 rad)
    dq = 2.0 * np.minimum(np.linalg.norm(fk[:, 3:] - ee_pose[:, 3:], axis=1),
                          np.linalg.norm(fk[:, 3:] + ee_pose[:, 3:], axis=1))
    bad = np.flatnonzero((dp > EE_POSE_TOL_M) | (dq > EE_POSE_TOL_RAD))
    if bad.size:
        k = int(bad[0])
        raise InputError("ee_pose", f"row {k} is {dp[k] * 1e3:.2f} mm / {np.degrees(dq[k]):.3f} deg from the forward "
                                    f"kinematics of joints[{k}] (allowed {EE_POSE_TOL_M * 1e3:g} mm / "
                                    f"{np.degrees(EE_POSE_TOL_RAD):.3f} deg): the joints and the poses contradict")


@dataclass(frozen=True, eq=False)
class Observation(_SeenSteps):
    """What the planner sees at step ``t`` of a phase — the one observation type (the planner's input,
    ``hybrid_planner.planner.Observation``; the evaluation's
    :class:`~hybrid_planner.evaluation.executor.ExecutorObservation` extends it).

    Every part is validated once, when the observation is built (shapes, NaN, unit quaternions,
    joint limits, ``ee_pose`` against the forward kinematics of ``joints``: about 1 ms), and kept as a
    read-only copy; the masked ``history`` is packed then too.

    Attributes:
        t: current step (0..33); rows 0..t were executed and seen.
        joints: (t+1, 7) rad, row t = now.
        ee_pose: (t+1, 7) end-effector poses (x, y, z, w, i, j, k).
        target: (7,) the phase's target pose.
        ghost_spheres: (t+1, 61, 4) m, the other robot as seen.
        panda_spheres: (t+1, 61, 4) m, the actuated Panda's spheres.
        ghost_future: (34 + a, 61, 4) the other robot over the whole phase and, optionally, ``a >= 0``
            steps after it (what it does while the arm waits at the target) — for the ``oracle``
            forecast in evaluation only; None otherwise.
        velocity: (7,) rad/s measured now, or None (informational).
        ghost_before: (k, 61, 4) m, the other robot as seen in the ``k`` steps *before* this phase
            began (oldest first), or None. Not part of the policy's history; forecasts use it so that
            the ghost's motion is known at the phase start too (a phase starts while it moves).
        joints_before: (k, 7) rad, the arm's joints in the ``k`` steps before this phase began (oldest
            first; the row after the last one is ``joints[0]``), or None. Not part of the policy's
            history; the refinement keeps the plan's first differences continuous with them
            (``Planner(history_steps=...)``), since a phase starts while the arm still settles.
        other_plan: (34 + a, N, 4) m, the other arm's **committed plan** for this phase as world spheres
            at every phase step (row s = step s; rows after 33: ``a >= 0`` steps after the phase), as a
            controller that runs both arms knows it; None when the other arm is not ours. The
            ``"auto"`` forecast then plans against it (``"committed"``) instead of guessing. Rows up to
            ``t`` are replaced by what was seen.
    """

    ghost_future: np.ndarray | None = None
    velocity: np.ndarray | None = None
    ghost_before: np.ndarray | None = None
    joints_before: np.ndarray | None = None
    other_plan: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = self.t
        check_int_in("t", t, 0, STEPS_PER_PHASE - 1, note=" (a step)", verb="must be")
        n = int(t) + 1
        object.__setattr__(self, "t", int(t))
        # make_history validates every part (shapes, NaN, unit quaternions)
        hist = make_history(int(t), self.joints, self.ee_pose, self.target, self.ghost_spheres, self.panda_spheres)
        parts = split_history(hist)
        for name in ("joints", "ee_pose", "target", "ghost_spheres", "panda_spheres"):
            a = np.array(getattr(parts, name), copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "_history", hist)
        hist.setflags(write=False)
        _check_consistent(self.joints, self.ee_pose)
        gr = self.ghost_spheres[..., 3]  # finite already (make_history); a radius must not be negative
        if gr.size and np.any(gr < 0):
            raise OutOfRangeError("ghost_spheres", f"sphere radii (column 3) must be >= 0 m, got min {gr.min():.6g}")
        if self.ghost_future is not None:
            gf = as_array("ghost_future", self.ghost_future, (None, None, 4)).copy()
            if gf.shape[0] < STEPS_PER_PHASE:
                raise ShapeError("ghost_future", f"expected (34 + a, N, 4) spheres with at least {STEPS_PER_PHASE} "
                                                 f"rows (the phase, then a >= 0 rows after it), got {gf.shape}")
            gf.setflags(write=False)
            object.__setattr__(self, "ghost_future", gf)
        if self.ghost_before is not None:
            gb = as_array("ghost_before", self.ghost_before, (None,) + self.ghost_spheres.shape[1:]).copy()
            gb.setflags(write=False)
            object.__setattr__(self, "ghost_before", gb)
        if self.joints_before is not None:
            jb = as_array("joints_before", self.joints_before, (None, N_JOINTS)).copy()
            jb.setflags(write=False)
            object.__setattr__(self, "joints_before", jb)
        for name in ("ghost_future", "ghost_before", "other_plan"):
            arr = getattr(self, name)
            if name == "other_plan" and arr is not None:
                arr = as_array("other_plan", arr, (None,) + self.ghost_spheres.shape[1:]).copy()
                if arr.shape[0] < STEPS_PER_PHASE:
                    raise ShapeError("other_plan", f"expected (34 + a, {self.ghost_spheres.shape[1]}, 4) spheres with at "
                                                   f"least {STEPS_PER_PHASE} rows (the phase, then a >= 0 after it), got {arr.shape}")
                arr.setflags(write=False)
                object.__setattr__(self, "other_plan", arr)
            if arr is not None and arr.size and np.any(arr[..., 3] < 0):
                raise OutOfRangeError(name, f"sphere radii (column 3) must be >= 0 m, got min {arr[..., 3].min():.6g}")
        if self.velocity is not None:
            v = as_array("velocity", self.velocity, (N_JOINTS,)).copy()
            v.setflags(write=False)
            object.__setattr__(self, "velocity", v)
        del n

    @property
    def history(self) -> np.ndarray:
        """(34, 509) masked history (:func:`hybrid_planner.observation.make_history`), read-only."""
        return self._history  # type: ignore[attr-defined]  # set in __post_init__

    @property
    def q_current(self) -> np.ndarray:
        """(7,) rad, the joints now."""
        return self.joints[-1]

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_parts(cls, joints: ArrayLike, target: np.ndarray, ghost_spheres: ArrayLike, *,
                   ee_pose: np.ndarray | None = None, panda_spheres: np.ndarray | None = None, t: int | None = None,
                   ghost_future: np.ndarray | None = None, velocity: np.ndarray | None = None,
                   other_plan: np.ndarray | None = None, robot: RobotModel | None = None,
                   spheres: SphereModel | None = None) -> "Observation":
        """From named parts; end-effector poses and Panda spheres are computed by FK when omitted.

        Args:
            joints: (t+1, 7) rad executed so far (or (7,) at the phase start).
            target: (7,) target pose.
            ghost_spheres: (t+1, 61, 4) m seen so far (or (61, 4) at the phase start).
            ee_pose, panda_spheres: optional; FK of ``joints`` by default.
            t: the current step (default ``len(joints) - 1``).
            other_plan: the other arm's committed plan (see the class attributes), or None.
        """
        from .robot import load_panda
        from .robot.sphere_kinematics import sphere_positions
        from .robot.spheres import load_sphere_model

        q = as_array("joints", joints, ndim_options=(1, 2))
        q = q[None] if q.ndim == 1 else q
        g = as_array("ghost_spheres", ghost_spheres, ndim_options=(2, 3))
        g = g[None] if g.ndim == 2 else g
        if t is None:
            t = q.shape[0] - 1
        robot = load_panda() if robot is None else robot
        if q.shape[-1] != N_JOINTS:
            raise ShapeError("joints", f"expected (t+1, 7) rad, got {q.shape}")
        robot.limits.check_positions(q, "joints")
        ee = robot.ee_pose(q) if ee_pose is None else ee_pose
        if panda_spheres is None:
            panda_spheres = sphere_positions(robot, load_sphere_model("panda") if spheres is None else spheres, q)
        return cls(t, q, ee, target, g, panda_spheres, ghost_future, velocity, other_plan=other_plan)

    @classmethod
    def from_history(cls, history: ArrayLike, *, ghost_future: np.ndarray | None = None,
                     velocity: np.ndarray | None = None, other_plan: np.ndarray | None = None) -> "Observation":
        """From a (34, 509) masked history (:func:`hybrid_planner.observation.split_history`).

        Its joints are checked against the Panda's position limits here (the error names ``history``),
        NaN or inf by the part they are in (joints, target, ghost spheres, ...)."""
        p = split_history(history)
        check_joints("history", p.joints, what="the joints (columns 0..6)")
        return cls(p.t, p.joints, p.ee_pose, p.target, p.ghost_spheres, p.panda_spheres, ghost_future, velocity,
                   other_plan=other_plan)

    @classmethod
    def from_state(cls, q: ArrayLike, target_pose: ArrayLike, other_q: ArrayLike, *,
                   placement: str | ArrayLike = "mirror_x", x_offset: float = 1.0,
                   other_history: ArrayLike | None = None, q_history: ArrayLike | None = None,
                   other_plan_q: ArrayLike | None = None, velocity: ArrayLike | None = None,
                   robot: RobotModel | None = None, spheres: SphereModel | None = None) -> "Observation":
        """From joint states — what a controller of two robots has — instead of a thesis history.

        The other arm is a Panda: its spheres are the shipped sphere model at ``other_q``, placed by
        ``placement`` (as the datasets' and the evaluation's ghost; ``placement="mirror_x"``, 1 m away,
        is the shipped recordings' setup, so the ``"auto"`` forecast can use them). Every joint array is
        checked here (shape, finite, within the Panda's position limits); errors name the argument.

        Args:
            q: (7,) rad, the arm's joints now (the phase's first step), or (t+1, 7) executed this phase.
            target_pose: (7,) the phase's target pose (x, y, z, w, i, j, k).
            other_q: (7,) rad, the other arm's joints now, or (t+1, 7): one row per row of ``q``.
            placement: where the other arm stands: ``"mirror_x"``, ``"rotate_180"`` or a (4, 4) map of
                world points (:func:`~hybrid_planner.robot.mesh_distance.placement_matrix`).
            x_offset: m, the x shift of the named placements.
            other_history: (k, 7) rad, the other arm's joints at the ``k`` steps (``DT`` apart) before
                ``other_q``'s first row, oldest first, or None: lets the forecast see how it moves now.
            q_history: (k, 7) rad, our joints before ``q``'s first row (``joints_before``), or None.
            other_plan_q: (34 + a, 7) rad, the other arm's committed plan for this phase, or None
                (the ``"auto"`` forecast then plans against it).
            velocity: (7,) rad/s now, or None.
            robot, spheres: the robot and sphere model of both arms (default the Panda's).
        """
        return cls(**state_parts(q, target_pose, other_q, placement=placement, x_offset=x_offset,
                                 other_history=other_history, q_history=q_history, other_plan_q=other_plan_q,
                                 velocity=velocity, robot=robot, spheres=spheres))

    @classmethod
    def from_rows(cls, rows: ArrayLike, *, t: int | None = None, layout: TableLayout = COLLISION_AVOIDANCE_TABLE,
                  keep_future: bool = False) -> "Observation":
        """From a block of consecutive rows of one phase of a wide table (thesis table 3.2).

        Args:
            rows: (n, 522) rows of one episode and phase with steps 0..n-1, in order.
            t: the current step (default ``n - 1``); rows after ``t`` are the future.
            layout: the table layout (column groups are looked up by name only).
            keep_future: with all 34 rows, keep their ghost spheres as ``ghost_future`` (for the
                oracle forecast; evaluation only).
        """
        cols = {k: layout[k] for k in ("joints", "ee_pose", "target", "ghost_spheres", "panda_spheres")}
        R = as_array("rows", rows, (None, layout.n_columns))
        if R.shape[0] < 1:
            raise ShapeError("rows", "needs at least one row")
        for key in ("episode", "phase"):
            if key in layout.names:
                col = R[:, layout.index(key)]
                if np.any(col != col[0]):
                    raise InputError("rows", f"rows must come from one {key}; got {sorted(set(col.tolist()))}")
        if "step" in layout.names:
            steps = R[:, layout.index("step")]
            if not np.array_equal(steps, np.arange(R.shape[0])):
                raise InputError("rows", f"the step column must run 0..{R.shape[0] - 1} in order, got {steps[:6].tolist()}...")
        n = R.shape[0] if t is None else int(t) + 1
        if t is not None and not 0 <= int(t) < R.shape[0]:
            raise OutOfRangeError("t", f"must be in [0, {R.shape[0] - 1}] for {R.shape[0]} rows, got {t}")
        seen = R[:n]
        joints = seen[:, cols["joints"]][:, :N_JOINTS]
        ghost = seen[:, cols["ghost_spheres"]].reshape(n, N_SPHERES, 4)
        panda = seen[:, cols["panda_spheres"]].reshape(n, N_SPHERES, 4)
        future = None
        if keep_future:
            if R.shape[0] != STEPS_PER_PHASE:
                raise ShapeError("rows", f"keep_future needs all {STEPS_PER_PHASE} rows of the phase, got {R.shape[0]}")
            future = R[:, cols["ghost_spheres"]].reshape(STEPS_PER_PHASE, N_SPHERES, 4)
        return cls(n - 1, joints, seen[:, cols["ee_pose"]], seen[0, cols["target"]], ghost, panda, future)
