"""Per-phase training tensors and on-the-fly masked-history batches.

A :class:`PhaseSet` holds, for P phases, everything the histories are built from — joints,
end-effector poses, the target, the ghost's and the Panda's spheres over the 34 steps — i.e.
the phase's *full* rows (P, 34, 509). A training sample is a pair (phase p, step t); its masked
history (rows 0..t, target everywhere) is cut from the normalised full rows inside the batch
(:class:`PhaseBatcher`), so nothing ever materialises all 34 histories of every phase
(that would be 34 times the data: ~2.8 GB for 1,200 phases).

Sources: :meth:`PhaseSet.from_dataset` (the collision-avoidance dataset's train or eval split,
through ``Dataset.phase``) and :func:`synthetic_phases` (min-jerk joint motions with FK poses
and spheres, and a moving sphere cloud as the ghost: for tests and smoke runs).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from .._validate import SeedLike, as_array, check_positive_int, rng_from
from ..errors import InputError, ShapeError
from ..observation import OBS_DIM, OBS_LAYOUT, _pack, make_history
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    import torch

    from ..datasets.storage import Dataset

__all__ = ["PhaseSet", "synthetic_phases", "PhaseBatcher"]


@dataclass(frozen=True)
class PhaseSet:
    """P phases of per-step data (numpy, float64).

    Attributes:
        q: (P, 34, 7) rad.  ee_pose: (P, 34, 7) poses (w >= 0).  target: (P, 7).
        ghost_spheres, panda_spheres: (P, 34, 61, 4) m.
        episode, phase: (P,) int: where each phase came from (-1 if synthetic).
    """

    q: np.ndarray
    ee_pose: np.ndarray
    target: np.ndarray
    ghost_spheres: np.ndarray
    panda_spheres: np.ndarray
    episode: np.ndarray
    phase: np.ndarray

    def __post_init__(self):
        P = as_array("q", self.q, (None, STEPS_PER_PHASE, N_JOINTS)).shape[0]
        as_array("ee_pose", self.ee_pose, (P, STEPS_PER_PHASE, 7))
        as_array("target", self.target, (P, 7))
        as_array("ghost_spheres", self.ghost_spheres, (P, STEPS_PER_PHASE, None, 4))
        as_array("panda_spheres", self.panda_spheres, (P, STEPS_PER_PHASE, None, 4))
        if P == 0:
            raise ShapeError("q", "a PhaseSet needs at least one phase")

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def rows(self, dtype: DTypeLike = np.float32) -> np.ndarray:
        """(P, 34, 509) full (unmasked) observation rows."""
        tgt = np.broadcast_to(self.target[:, None, :], self.q.shape[:2] + (7,))
        return _pack(self.q, self.ee_pose, tgt, self.ghost_spheres, self.panda_spheres).astype(dtype)

    def actions(self, space: str) -> np.ndarray:
        """(P, 34, 7) what the model predicts: joints (``joint``) or end-effector poses (``cartesian``)."""
        if space == "joint":
            return self.q
        if space == "cartesian":
            return self.ee_pose
        from ..errors import UnknownNameError
        raise UnknownNameError("space", f"unknown space {space!r}; valid: 'joint', 'cartesian'")

    def history(self, i: int, t: int) -> np.ndarray:
        """The (34, 509) masked history of phase ``i`` at step ``t`` (:func:`make_history`)."""
        n = int(t) + 1
        return make_history(int(t), self.q[i, :n], self.ee_pose[i, :n], self.target[i], self.ghost_spheres[i, :n],
                            self.panda_spheres[i, :n])

    def subset(self, idx: ArrayLike) -> PhaseSet:
        idx = np.asarray(idx, dtype=int)
        return PhaseSet(*(getattr(self, f)[idx] for f in ("q", "ee_pose", "target", "ghost_spheres", "panda_spheres",
                                                             "episode", "phase")))

    @classmethod
    def from_dataset(cls, dataset: Dataset, split: str = "train", *, max_episodes: int | None = None,
                     progress: bool = False) -> PhaseSet:
        """Every phase of the ``split`` episodes of a collision-avoidance ``Dataset``."""
        episodes = np.asarray(dataset.split(split))
        if max_episodes is not None:
            episodes = episodes[: check_positive_int("max_episodes", max_episodes)]
        if episodes.size == 0:
            raise InputError("split", f"the {split!r} split of {dataset!r} has no episodes")
        it = episodes
        if progress:
            from tqdm.auto import tqdm
            it = tqdm(episodes, desc=f"loading {split}", unit="episode", leave=False)
        parts: dict[str, list] = {k: [] for k in ("q", "ee_pose", "target", "ghost_spheres", "panda_spheres",
                                                  "episode", "phase")}
        for ep in it:
            for ph in range(3):
                p = dataset.phase(int(ep), ph)
                if p.ghost_spheres is None:
                    raise InputError("dataset", "policies train on the collision-avoidance dataset (it has a ghost)")
                for k in ("q", "ee_pose", "target", "ghost_spheres", "panda_spheres"):
                    parts[k].append(np.asarray(getattr(p, k), dtype=np.float64))
                parts["episode"].append(int(ep))
                parts["phase"].append(ph)
        return cls(**{k: np.asarray(v) if k in ("episode", "phase") else np.stack(v) for k, v in parts.items()})


def synthetic_phases(n_phases: int = 16, seed: SeedLike = 0) -> PhaseSet:
    """Synthetic phases for tests: min-jerk joint motions between random configurations near home.

    Each phase moves from ``q_a`` to ``q_b`` along ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``; poses and
    spheres come from FK; the target is the final pose; the "ghost" is the Panda's sphere set of a
    second random motion placed opposite ((x, y, z) -> (1 - x, -y, z)).
    """
    from ..robot import HOME_Q, load_panda
    from ..robot.mesh_distance import apply_placement_spheres
    from ..robot.pose import canonical_quat
    from ..robot.sphere_kinematics import sphere_positions
    from ..robot.spheres import load_sphere_model
    from ..smoothness import min_jerk

    n = check_positive_int("n_phases", n_phases)
    rng = rng_from(seed)
    robot = load_panda()
    spheres = load_sphere_model("panda")
    lo, hi = robot.limits.q_min + 0.3, robot.limits.q_max - 0.3
    def motion() -> np.ndarray:
        qa = np.clip(HOME_Q + rng.uniform(-0.5, 0.5, N_JOINTS), lo, hi)
        qb = np.clip(qa + rng.uniform(-0.8, 0.8, N_JOINTS), lo, hi)
        return min_jerk(qa, qb, STEPS_PER_PHASE)

    Q, EE, T, G, S = [], [], [], [], []
    for _ in range(n):
        q = motion()
        ee = robot.ee_pose(q)
        ee[:, 3:] = canonical_quat(ee[:, 3:])
        g = apply_placement_spheres(sphere_positions(robot, spheres, motion()), "rotate_180")
        Q.append(q)
        EE.append(ee)
        T.append(ee[-1].copy())
        G.append(g)
        S.append(sphere_positions(robot, spheres, q))
    return PhaseSet(np.stack(Q), np.stack(EE), np.stack(T), np.stack(G), np.stack(S),
                    np.full(n, -1), np.zeros(n, dtype=int))


class PhaseBatcher:
    """Seeded mini-batches of (masked normalised history, step t, normalised action).

    Args:
        rows_n: (P, 34, 509) torch float32 normalised full rows (see :meth:`PhaseSet.rows`).
        actions_n: (P, 34, 7) torch float32 normalised actions.
        batch_size: samples per batch (the last batch of an epoch may be smaller).

    An epoch is every (phase, t) pair once, in the order of a permutation drawn from the passed
    generator; the history of each sample is masked inside the batch (rows after t zero except the
    target columns).
    """

    def __init__(self, rows_n: torch.Tensor, actions_n: torch.Tensor, batch_size: int):
        import torch

        self.rows_n, self.actions_n = rows_n, actions_n
        self.batch_size = check_positive_int("batch_size", batch_size)
        self.P = int(rows_n.shape[0])
        target = np.zeros(OBS_DIM, dtype=bool)
        target[OBS_LAYOUT["target"]] = True
        self.target_cols = torch.as_tensor(target, device=rows_n.device)
        self.steps = torch.arange(STEPS_PER_PHASE, device=rows_n.device)

    @property
    def n_samples(self) -> int:
        return self.P * STEPS_PER_PHASE

    def __len__(self) -> int:
        return -(-self.n_samples // self.batch_size)

    def batch(self, p: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The batch of phases ``p`` (B,) at steps ``t`` (B,) (long tensors on the rows' device):
        masked normalised histories (B, 34, 509), ``t`` and normalised actions (B, 34, 7)."""
        import torch

        rows = self.rows_n[p]
        keep = (self.steps[None, :, None] <= t[:, None, None]) | self.target_cols
        return torch.where(keep, rows, torch.zeros((), dtype=rows.dtype, device=rows.device)), t, self.actions_n[p]

    def epoch(self, generator: torch.Generator) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Iterate one epoch; the permutation comes from ``generator`` (a CPU torch.Generator)."""
        import torch

        perm = torch.randperm(self.n_samples, generator=generator).to(self.rows_n.device)
        for i in range(0, self.n_samples, self.batch_size):
            idx = perm[i:i + self.batch_size]
            yield self.batch(idx // STEPS_PER_PHASE, idx % STEPS_PER_PHASE)
