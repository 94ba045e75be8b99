"""The model's observation: a 509-dim step vector and the 34-step masked history.

Step layout (design.md)::

    joints (7 rad) | ee_pose (7) | target (7) | ghost_spheres (61 x 4) | panda_spheres (61 x 4)

The history for step ``t`` of a phase is a (34, 509) array whose rows ``0..t`` hold what
has been executed and seen; rows after ``t`` are zero except the target pose, which is
known from the start.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ._validate import as_array
from .columns import N_SPHERES, TableLayout
from .errors import OutOfRangeError, ShapeError
from .limits import N_JOINTS, STEPS_PER_PHASE
from .pose import validate_pose

__all__ = [
    "OBS_LAYOUT",
    "OBS_DIM",
    "HISTORY_SHAPE",
    "HistoryParts",
    "pack_step",
    "unpack_step",
    "make_history",
    "split_history",
    "history_mask",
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


def pack_step(joints, ee_pose, target, ghost_spheres, panda_spheres) -> np.ndarray:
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


def _pack(joints, ee_pose, target, ghost, panda) -> np.ndarray:
    lead = np.broadcast_shapes(joints.shape[:-1], ee_pose.shape[:-1], target.shape[:-1], ghost.shape[:-2], panda.shape[:-2])
    out = np.empty(lead + (OBS_DIM,))
    out[..., _SLICES["joints"]] = joints
    out[..., _SLICES["ee_pose"]] = ee_pose
    out[..., _SLICES["target"]] = target
    out[..., _SLICES["ghost_spheres"]] = ghost.reshape(ghost.shape[:-2] + (4 * N_SPHERES,))
    out[..., _SLICES["panda_spheres"]] = panda.reshape(panda.shape[:-2] + (4 * N_SPHERES,))
    return out


def unpack_step(step) -> MappingProxyType:
    """Split (..., 509) step vectors into named parts; spheres come back as (..., 61, 4)."""
    arr = as_array("step", step)
    if arr.shape[-1:] != (OBS_DIM,):
        raise ShapeError("step", f"last dimension must be {OBS_DIM}, got shape {arr.shape}")
    out = {k: arr[..., s] for k, s in _SLICES.items()}
    for k in ("ghost_spheres", "panda_spheres"):
        out[k] = out[k].reshape(arr.shape[:-1] + (N_SPHERES, 4))
    return MappingProxyType(out)


@dataclass(frozen=True)
class HistoryParts:
    """The seen part of a phase, split back from a masked history.

    Attributes:
        t: current step index (0..33): rows 0..t were seen.
        joints: (t+1, 7) rad.  ee_pose: (t+1, 7).  target: (7,).
        ghost_spheres, panda_spheres: (t+1, 61, 4) m.
    """

    t: int
    joints: np.ndarray
    ee_pose: np.ndarray
    target: np.ndarray
    ghost_spheres: np.ndarray
    panda_spheres: np.ndarray


def make_history(t: int, joints, ee_pose, target, ghost_spheres, panda_spheres) -> np.ndarray:
    """The (34, 509) masked history at step ``t`` of a phase.

    Args:
        t: current step, 0..33.
        joints: (t+1, 7) rad executed so far (row ``t`` = now).
        ee_pose: (t+1, 7) poses.
        target: (7,) the phase's target pose.
        ghost_spheres: (t+1, 61, 4) m, the other robot as seen.
        panda_spheres: (t+1, 61, 4) m.
    """
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < STEPS_PER_PHASE:
        raise OutOfRangeError("t", f"must be an integer step in [0, {STEPS_PER_PHASE - 1}], got {t!r}")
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


def split_history(history) -> HistoryParts:
    """Split a (34, 509) masked history back into its parts; ``t`` is the last seen row.

    A seen row always has a unit end-effector quaternion, an unseen row has zeros there,
    which is how ``t`` is recovered. Raises if the history is not of that form.
    """
    h = as_array("history", history, HISTORY_SHAPE)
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
