"""The user-facing diffusion policy: masked history in, batched 34-step proposals out.

``policy.sample(history, n=8, generator=torch.Generator().manual_seed(0))`` validates the
history ((34, 509) or (B, 34, 509), finite, row 0 seen), normalises it, runs the 10-step DDIM
reverse diffusion for ``n`` proposals per history and undoes the normalisation. Joint-space
models return the joints (and their FK poses); Cartesian models return poses — quaternions
normalised and mapped to w >= 0 — and the joints found by the foundation IK
(:func:`hybrid_planner.robot.ik.solve_ik_trajectory`), warm-started step to step.

For the joints of a Cartesian proposal the executed past is kept: rows ``0..t`` are the joints of
the history, and rows ``t+1..33`` are solved from the predicted poses starting at the current
joints ``q_t`` (each step seeded by the previous solution), so the trajectory continues from the
real state on the same IK branch.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_array, check_cap, check_int_in, check_positive_int
from ..errors import OutOfRangeError, ShapeError
from ..observation import HISTORY_SHAPE, OBS_LAYOUT
from ..policy_api import Proposal
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from ._deps import require_torch
from .actions import decode_actions, encode_actions
from .config import MAX_SAMPLES

if TYPE_CHECKING:
    import torch

    from ..robot.ik import IKTrajectoryResult
    from .config import PolicyConfig
    from .diffusion import DiffusionModel
else:
    torch = require_torch()

__all__ = ["Proposals", "DiffusionPolicy", "validate_histories", "canonical_poses", "MAX_SAMPLES", "MAX_SEED"]

#: Largest seed :meth:`DiffusionPolicy.make_generator` accepts (what both torch and numpy take).
MAX_SEED = 2**63 - 1

_EE_Q = slice(OBS_LAYOUT["ee_pose"].start + 3, OBS_LAYOUT["ee_pose"].stop)
_JOINTS = OBS_LAYOUT["joints"]
_EE_POSE = OBS_LAYOUT["ee_pose"]


@dataclass(frozen=True, kw_only=True)
class Proposals(Proposal):
    """Sampled trajectories for one history (shapes ``(n, 34, 7)``) or a batch (``(B, n, 34, 7)``):
    a :class:`~hybrid_planner.policy_api.Proposal` with the diffusion policy's extras as fields.

    Attributes:
        joints: rad. For Cartesian models: the history's joints up to ``t``, then IK.
        poses: (x, y, z, w, i, j, k), w >= 0: predicted (Cartesian) or FK of ``joints`` (joint space).
        space: ``joint`` or ``cartesian``.  model: the policy's name.
        t: the current step of each history (int, or (B,) ints).
        ik_success: (…, n, 34) bool — every step reached by IK (all True for joint-space models).
        ik_pos_error_m: (…, n, 34) IK position error, m (zeros for joint-space models).
        sample_time_s: wall time of normalisation + reverse diffusion + denormalisation.
        ik_time_s: wall time of IK / FK.
    """

    poses: np.ndarray
    space: str
    model: str
    t: int | np.ndarray
    ik_success: np.ndarray = field(repr=False)
    ik_pos_error_m: np.ndarray = field(repr=False)
    sample_time_s: float = 0.0
    ik_time_s: float = 0.0

    @property
    def n(self) -> int:
        return int(self.joints.shape[-3])


def validate_histories(history: ArrayLike) -> tuple[np.ndarray, bool]:
    """(B, 34, 509) float64 histories and whether the input was a single (34, 509) one.

    Raises :class:`ShapeError` for other shapes or an empty row 0, :class:`NonFiniteError` for NaN/inf.
    """
    arr = as_array("history", history, ndim_options=(2, 3))
    single = arr.ndim == 2
    batch = arr[None] if single else arr
    if batch.shape[1:] != HISTORY_SHAPE:
        raise ShapeError("history", f"expected shape {HISTORY_SHAPE} or (B, {HISTORY_SHAPE[0]}, {HISTORY_SHAPE[1]}), got {arr.shape}")
    if batch.shape[0] == 0:
        raise ShapeError("history", "the batch is empty")
    qn = np.linalg.norm(batch[:, 0, _EE_Q], axis=-1)
    if np.any(np.abs(qn - 1.0) > 1e-3):
        b = int(np.argmax(np.abs(qn - 1.0)))
        raise ShapeError("history", f"row 0 of history {b} has no unit end-effector quaternion (|q| = {qn[b]:.3g}): "
                                    "a history always holds at least the current step (see observation.make_history)")
    return batch, single


def canonical_poses(poses: np.ndarray) -> np.ndarray:
    """Poses (..., 7) with the quaternion normalised and mapped to w >= 0."""
    from ..robot.pose import canonical_quat

    out = np.array(poses, dtype=np.float64)
    q = out[..., 3:7]
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(norm > 1e-9, q / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0, 0.0]))
    out[..., 3:7] = canonical_quat(q)
    return out


class DiffusionPolicy:
    """A trained diffusion policy (wraps a :class:`~hybrid_planner.policies.diffusion.DiffusionModel`).

    Args:
        model: the model (EMA weights).
        meta: the checkpoint's JSON (config, normalisers, training facts), if loaded from one.
        device: where the network runs (``"cpu"``, ``"cuda"``).
        ik_kwargs: passed to :func:`hybrid_planner.robot.ik.solve_ik_trajectory` for Cartesian models
            (e.g. ``config=IKConfig(max_restarts=0)``).
        inpaint: sample *given* the executed steps ``0..t`` of the history (their joints, or their
            end-effector poses for a Cartesian model): at every denoising step the model's estimate of
            those rows is replaced by what was executed (:class:`~hybrid_planner.policies.sampling.Known`),
            so the proposal starts where the arm is. False: the rows are sampled like the rest (and a
            planner replaces them afterwards).
        runtime: what runs the reverse diffusion: ``"torch"`` (default) or ``"onnx"`` — the same fast
            sampler exported as one graph and run by ONNX Runtime on ``onnx_threads`` threads
            (:mod:`~hybrid_planner.policies.onnx_runtime`; the same samples to float32 round-off, several
            times faster at batch 1 on a CPU; each new (histories, samples, steps) shape is exported once,
            a few seconds, and cached on disk). Needs the ``onnx`` extra. Inpainting and non-CPU devices
            sample with torch.
        onnx_threads: ONNX Runtime's intra-op threads (``runtime="onnx"``; default 1).
        num_inference_steps: DDIM steps of a sample when the call does not say (default None: the
            checkpoint's, 10); fewer is faster and lossy (docs/policies.md → Fewer DDIM steps).
    """

    #: :class:`~hybrid_planner.policy_api.Policy`: :meth:`sample` draws its noise from a ``torch.Generator``.
    uses_torch = True

    def __init__(self, model: DiffusionModel, meta: dict | None = None, device: str | torch.device = "cpu",
                 ik_kwargs: dict | None = None, inpaint: bool = False, runtime: str = "torch",
                 onnx_threads: int = 1, num_inference_steps: int | None = None):
        from .._validate import check_choice
        from ._deps import resolve_device
        from .onnx_runtime import RUNTIMES, OnnxSampler

        if not isinstance(inpaint, bool):
            raise OutOfRangeError("inpaint", f"expected True or False, got {inpaint!r}")
        self.inpaint = inpaint
        self.runtime = check_choice("runtime", runtime, RUNTIMES)
        check_positive_int("onnx_threads", onnx_threads)
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        self.meta = dict(meta or {})
        self.ik_kwargs = dict(ik_kwargs or {})
        self.num_inference_steps = None if num_inference_steps is None else self._check_steps(num_inference_steps)
        #: the ONNX Runtime sampler (``runtime="onnx"``), else None
        self.onnx: OnnxSampler | None = OnnxSampler(self.model, onnx_threads) if runtime == "onnx" else None

    # ------------------------------------------------------------------ facts
    @property
    def config(self) -> PolicyConfig:
        return self.model.config

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def space(self) -> str:
        return self.config.space

    @property
    def n_parameters(self) -> int:
        from .checkpoint import n_parameters

        return n_parameters(self.model.net)

    def __repr__(self) -> str:
        return (f"DiffusionPolicy({self.name!r}, size={self.config.size!r}, parameters={self.n_parameters:,}, "
                f"device={str(self.device)!r}, runtime={self.runtime!r})")

    # ------------------------------------------------------------------ I/O
    @classmethod
    def load(cls, directory: str | os.PathLike, device: str | torch.device = "cpu", **kwargs: Any) -> DiffusionPolicy:
        """Load a model folder (``model.safetensors`` + ``config.json``)."""
        from .checkpoint import load_model

        model, meta = load_model(directory, device)
        return cls(model, meta, device, **kwargs)

    def save(self, directory: str | os.PathLike, training: dict | None = None) -> Path:
        from .checkpoint import save_model

        return save_model(directory, self.model, training if training is not None else self.meta.get("training"))

    # ------------------------------------------------------------------ sampling
    @staticmethod
    def make_generator(seed: int) -> torch.Generator:
        """The CPU ``torch.Generator`` that :meth:`sample` expects, seeded (an integer in [0, :data:`MAX_SEED`])."""
        check_int_in("seed", seed, 0, MAX_SEED)
        return torch.Generator().manual_seed(int(seed))

    def _check_steps(self, steps: int) -> int:
        check_positive_int("num_inference_steps", steps)
        if steps > self.config.diffusion.num_train_timesteps:
            raise OutOfRangeError("num_inference_steps", f"must be <= {self.config.diffusion.num_train_timesteps}")
        return int(steps)

    def sample_actions(self, history: ArrayLike, n: int = 1, generator: torch.Generator | None = None,
                       num_inference_steps: int | None = None) -> np.ndarray:
        """Raw actions (n, 34, 7) — or (B, n, 34, 7) — straight from the model (Cartesian: canonical poses).

        Normalisation, the initial noise (drawn from ``generator``), the DDIM steps and the
        denormalisation are all included; no IK.
        """
        batch, single = validate_histories(history)
        out = self._sample(batch, n, generator, num_inference_steps)
        return out[0] if single else out

    def _sample(self, batch: np.ndarray, n: int, generator: torch.Generator | None,
                num_inference_steps: int | None) -> np.ndarray:
        check_positive_int("n", n)
        check_cap("n", n * batch.shape[0], "MAX_SAMPLES", MAX_SAMPLES, "trajectories (histories x n)")
        if num_inference_steps is None:
            num_inference_steps = self.num_inference_steps
        else:
            self._check_steps(num_inference_steps)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise OutOfRangeError("generator", f"expected a torch.Generator or None, got {type(generator).__name__}")
        with torch.inference_mode():
            h = torch.from_numpy(batch).to(self.device)  # float64: normalised in double, then cast
            known = None
            if self.inpaint:
                past = batch[:, :, _JOINTS] if self.space == "joint" else canonical_poses(batch[:, :, _EE_POSE])
                known = torch.from_numpy(encode_actions(past, self.space, self.config.rotation)).to(self.device)
            act = self.model.sample(h, n=n, generator=generator, num_inference_steps=num_inference_steps, known=known,
                                    runner=self.onnx)
            coords = act.to("cpu", torch.float64).numpy()
        return decode_actions(coords, self.space, self.config.rotation)

    def sample(self, history: ArrayLike, n: int = 1, generator: torch.Generator | None = None, *,
               num_inference_steps: int | None = None, ik: bool = True) -> Proposals:
        """``n`` proposals per history: joints and poses (see :class:`Proposals`).

        Args:
            history: (34, 509) or (B, 34, 509) masked histories (:func:`hybrid_planner.observation.make_history`).
            n: proposals per history.
            generator: a ``torch.Generator`` (CPU); the same generator state gives the same proposals.
            num_inference_steps: DDIM steps (default: the policy's ``num_inference_steps``, else the config's, 10).
            ik: Cartesian models only — solve IK for the joints (False: ``joints`` is NaN after ``t``).

        Returns:
            :class:`Proposals` — a :class:`~hybrid_planner.policy_api.Proposal` (what
            :class:`~hybrid_planner.planner.Planner` reads: ``joints``, ``sample_time_s``, ``ik_time_s``)
            with the poses and the IK's report; joints (n, 34, 7) rad, or (B, n, 34, 7) for a batch.
        """
        batch, single = validate_histories(history)
        t0 = time.perf_counter()
        act = self._sample(batch, n, generator, num_inference_steps)
        t1 = time.perf_counter()
        t_idx = _steps(batch)
        B = batch.shape[0]
        shape = (B, n, STEPS_PER_PHASE)
        from ..robot import load_panda

        robot = load_panda()
        if self.space == "joint":
            joints = act
            poses = robot.ee_pose(act.reshape(-1, N_JOINTS), check_limits=False).reshape(act.shape)
            ok, perr = np.ones(shape, dtype=bool), np.zeros(shape)
        else:
            poses = act
            joints = np.full(act.shape, np.nan)
            ok, perr = np.zeros(shape, dtype=bool), np.full(shape, np.nan)
            for b in range(B):
                t = int(t_idx[b])
                past = batch[b, : t + 1, _JOINTS].astype(np.float64)
                joints[b, :, : t + 1] = past
                ok[b, :, : t + 1], perr[b, :, : t + 1] = True, 0.0
                if not ik or t == STEPS_PER_PHASE - 1:
                    continue
                for k in range(n):
                    res = self._ik(poses[b, k, t + 1:], past[-1], seed=k)
                    joints[b, k, t + 1:] = res.q
                    ok[b, k, t + 1:] = res.success
                    perr[b, k, t + 1:] = res.pos_error_m
        t2 = time.perf_counter()
        sq = (lambda a: a[0]) if single else (lambda a: a)
        return Proposals(joints=sq(joints), poses=sq(poses), space=self.space, model=self.name,
                         t=int(t_idx[0]) if single else t_idx, ik_success=sq(ok), ik_pos_error_m=sq(perr),
                         sample_time_s=t1 - t0, ik_time_s=t2 - t1)

    def _ik(self, poses: np.ndarray, q0: np.ndarray, seed: int) -> IKTrajectoryResult:
        from ..robot.ik import IKConfig, solve_ik_trajectory

        kwargs = dict(self.ik_kwargs)
        kwargs.setdefault("config", IKConfig(max_restarts=2, check_reach=True))
        return solve_ik_trajectory(poses, q0, seed=seed, **kwargs)


def _steps(batch: np.ndarray) -> np.ndarray:
    """(B,) current step of each (validated) history: the last row with a unit ee quaternion."""
    seen = np.linalg.norm(batch[:, :, _EE_Q], axis=-1) > 0.5
    return np.array([int(np.flatnonzero(s)[-1]) for s in seen])
