"""The proposal interface of the planner: the :class:`Policy` protocol and the :class:`Proposal` it returns.

A policy proposes ``n`` whole-phase joint trajectories from the (34, 509) masked history
(:func:`hybrid_planner.observation.make_history`)::

    class MyPolicy:
        uses_torch = False                       # the planner hands it a numpy Generator

        def sample(self, history, n, generator) -> Proposal:
            t0 = time.perf_counter()
            q = ...                              # (n, 34, 7) rad
            return Proposal(q, sample_time_s=time.perf_counter() - t0, ik_time_s=0.0)

    Planner(policy=MyPolicy())

The shipped ones: :class:`hybrid_planner.planner.LinearInterpolationPolicy` (the non-learned
baseline) and :class:`hybrid_planner.policies.policy.DiffusionPolicy` (whose
:class:`~hybrid_planner.policies.policy.Proposals` is a :class:`Proposal` with the poses and the
IK's report). A plain ``(n, 34, 7)`` ndarray returned by ``sample`` still works: :func:`as_proposal`
wraps it with unknown timings (the planner then counts the whole call as sampling time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, Protocol, runtime_checkable

import numpy as np

from .errors import InputError, OptionalDependencyError, OutOfRangeError, ShapeError
from .policies.config import MODEL_NAMES
from .robot.limits import N_JOINTS, STEPS_PER_PHASE

if TYPE_CHECKING:
    import torch

__all__ = ["Policy", "Proposal", "POLICY_NAMES", "LINEAR_POLICY", "as_proposal", "proposal_joints",
           "policy_uses_torch", "make_generator"]

#: The name of the non-learned baseline (:class:`hybrid_planner.planner.LinearInterpolationPolicy`).
LINEAR_POLICY = "linear"
#: Names ``Planner(policy=...)`` accepts: the non-learned baseline and the shipped diffusion policies
#: (:data:`hybrid_planner.policies.MODEL_NAMES`).
POLICY_NAMES: tuple[str, ...] = (LINEAR_POLICY,) + tuple(MODEL_NAMES)


def _check_time(name: str, value: object) -> float | None:
    """``value`` as seconds (finite, >= 0), or None (unknown)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or value < 0:
        raise OutOfRangeError(name, f"expected seconds >= 0 or None (unknown), got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class Proposal:
    """The trajectories a policy proposed from one history, and the time they took.

    Attributes:
        joints: (n, 34, 7) rad, one whole-phase trajectory per sample (rows 0..t are replaced by
            the measured joints before refinement). A subclass that samples a batch of histories may
            hold (B, n, 34, 7) (:class:`~hybrid_planner.policies.policy.Proposals`); the planner
            always passes one history.
        sample_time_s: s spent sampling (all but the IK), or None: unknown — the planner then counts
            the call's wall time less ``ik_time_s``.
        ik_time_s: s spent in IK / FK (Cartesian proposals, the baseline's goal), or None: unknown (0).
        extras: anything else the policy reports (read-only), e.g. the baseline's IK result
            under ``"ik"``.
    """

    joints: np.ndarray
    sample_time_s: float | None = None
    ik_time_s: float | None = None
    extras: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "sample_time_s", _check_time("sample_time_s", self.sample_time_s))
        object.__setattr__(self, "ik_time_s", _check_time("ik_time_s", self.ik_time_s))
        if not isinstance(self.extras, Mapping):
            raise InputError("extras", f"expected a mapping, got {type(self.extras).__name__}")
        object.__setattr__(self, "extras", MappingProxyType(dict(self.extras)))


@runtime_checkable
class Policy(Protocol):
    """A proposal source for :class:`~hybrid_planner.planner.Planner`.

    Attributes:
        uses_torch: the policy samples with torch: the planner passes it a seeded CPU
            ``torch.Generator``; False: a seeded ``numpy.random.Generator``. An object without the
            attribute is taken as False (:func:`policy_uses_torch`), so a class with only ``sample``
            is still a policy for the planner (``isinstance(obj, Policy)`` needs both members).
    """

    uses_torch: bool

    def sample(self, history: np.ndarray, n: int, generator: Any) -> Proposal:
        """``n`` proposals from one (34, 509) masked history (read: the planner passes a copy).

        Args:
            history: (34, 509) masked history (:func:`hybrid_planner.observation.make_history`).
            n: proposals to draw (>= 1).
            generator: the sampling generator (see ``uses_torch``); the same state must give the
                same proposals.

        Returns:
            a :class:`Proposal` with (n, 34, 7) joints in rad (a plain ndarray of that shape is
            accepted too, see :func:`as_proposal`).
        """
        ...


def as_proposal(out: object) -> Proposal:
    """What ``policy.sample`` returned, as a :class:`Proposal`: a Proposal as it is, a plain ndarray
    of joints (n, 34, 7) — or (34, 7), one trajectory — wrapped with unknown timings.

    Raises:
        InputError: anything else (named ``policy.sample``).
    """
    if isinstance(out, Proposal):
        return out
    if isinstance(out, np.ndarray):
        return Proposal(out)
    raise InputError("policy.sample", f"returned a {type(out).__name__}; expected a hybrid_planner.policy_api."
                                      f"Proposal or an (n, {STEPS_PER_PHASE}, {N_JOINTS}) ndarray of joints (rad)")


def proposal_joints(proposal: Proposal) -> np.ndarray:
    """(n, 34, 7) float64 joints of ``proposal`` ((34, 7) becomes one proposal).

    Raises:
        ShapeError: any other shape (named ``policy.sample``).
    """
    props = np.asarray(proposal.joints, dtype=float)
    if props.ndim == 2:
        props = props[None]
    if props.ndim != 3 or props.shape[1:] != (STEPS_PER_PHASE, N_JOINTS):
        raise ShapeError("policy.sample", f"expected (n, {STEPS_PER_PHASE}, {N_JOINTS}) joints, got {props.shape}")
    return props


def policy_uses_torch(policy: object) -> bool:
    """``policy.uses_torch`` (False where the policy has no such attribute).

    Raises:
        InputError: it is not a bool (named ``policy.uses_torch``).
    """
    value = getattr(policy, "uses_torch", False)
    if not isinstance(value, (bool, np.bool_)):
        raise InputError("policy.uses_torch", f"expected True or False, got {value!r}")
    return bool(value)


def make_generator(policy: object, seed: int) -> np.random.Generator | torch.Generator:
    """The seeded generator ``policy.sample`` expects: a CPU ``torch.Generator`` when
    :func:`policy_uses_torch`, else a ``numpy.random.Generator``.

    Args:
        policy: the policy.
        seed: an integer in [0, 2**63 - 1] (checked by the caller).

    Raises:
        OptionalDependencyError: the policy uses torch and torch is not installed.
    """
    if not policy_uses_torch(policy):
        return np.random.default_rng(int(seed))
    try:
        import torch
    except ImportError:
        raise OptionalDependencyError("torch", "torch") from None
    return torch.Generator().manual_seed(int(seed))
