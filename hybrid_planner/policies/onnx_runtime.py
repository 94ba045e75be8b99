"""The fast sampler as one ONNX graph, run by ONNX Runtime (``DiffusionPolicy(runtime="onnx")``).

Batch-1 sampling on a CPU is bound by per-operation latency, not by arithmetic: a 10-step sample of
the shipped joint transformer is about 1,500 small torch operations (docs/policies.md → Faster
sampling). This module exports the whole reverse diffusion of :mod:`~hybrid_planner.policies.sampling`
— the observation encoder and every DDIM step, unrolled, with the per-schedule caches folded in as
constants — into one graph and runs it with ONNX Runtime, whose per-node overhead is a fraction of
torch's eager dispatch. It is the **same maths**: the graph is traced from the fast sampler itself,
the initial noise is still drawn from the caller's ``torch.Generator`` (so a seed gives the same
proposals in both runtimes, to float32 round-off; ``tests/test_onnx_runtime.py``).

Why our own export and not ``torch.compile``: compiling the loop (inductor) made batch-1 sampling
about as fast, but took 110–140 s on this machine for every new batch shape; an export takes a few
seconds, and its file is cached on disk (:func:`onnx_cache_dir`), keyed by the weights, the shape
(histories, samples, DDIM steps) and the torch / ONNX Runtime versions.

What falls back to torch (the same samples, the torch speed): inpainting (``known`` rows), networks
or schedulers :func:`~hybrid_planner.policies.sampling.supports_fast` does not cover, devices other
than the CPU.

Needs the ``onnx`` extra (``pip install 'hybrid-planner[onnx]'``: ``onnx``, ``onnxruntime``).
"""

from __future__ import annotations

import hashlib
import os
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import OptionalDependencyError
from ..observation import HISTORY_SHAPE
from ..robot.limits import N_JOINTS, STEPS_PER_PHASE
from ._deps import require_torch

if TYPE_CHECKING:
    import torch
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler

    from .diffusion import DiffusionModel
else:
    torch = require_torch()

__all__ = ["RUNTIMES", "OnnxSampler", "onnx_cache_dir", "require_onnxruntime"]

#: The runtimes :class:`~hybrid_planner.policies.policy.DiffusionPolicy` samples with.
RUNTIMES = ("torch", "onnx")
#: The ONNX opset of the exported graphs.
OPSET = 17


def require_onnxruntime() -> Any:
    """The ``onnxruntime`` module (and ``onnx``, which the export needs), or
    :class:`~hybrid_planner.errors.OptionalDependencyError` naming the ``onnx`` extra."""
    try:
        import onnx  # noqa: F401  (torch's exporter writes the graph with it)
        import onnxruntime
    except ImportError:  # pragma: no cover - depends on the environment
        raise OptionalDependencyError("onnxruntime", "onnx") from None
    return onnxruntime


def onnx_cache_dir() -> Path:
    """Where exported graphs are kept: ``$HYBRID_PLANNER_CACHE/onnx``, else ``~/.cache/hybrid_planner/onnx``."""
    root = os.environ.get("HYBRID_PLANNER_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "hybrid_planner") / "onnx"


def _weights_digest(model: DiffusionModel) -> str:
    """sha256 (16 hex digits) of the network's parameters and buffers, in state-dict order."""
    h = hashlib.sha256()
    for k, v in model.net.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().to("cpu").contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


class _Loop(torch.nn.Module):
    """What is exported: normalised histories (B, 34, 509), their steps (B,) and the initial noise
    (B n, 34, 7) -> the denoised normalised actions (B n, 34, 7), by the fast sampler."""

    def __init__(self, model: DiffusionModel, scheduler: DDIMScheduler, B: int, n: int):
        super().__init__()
        self.model, self.scheduler, self.B, self.n = model, scheduler, B, n

    def forward(self, obs_n: torch.Tensor, t_idx: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        from .sampling import fast_sample

        return fast_sample(self.model, self.model.net.encode(obs_n, t_idx), x, self.B, self.n, self.scheduler)


class OnnxSampler:
    """The fast sampler of one model as ONNX Runtime sessions, one per (histories, samples, DDIM steps).

    Args:
        model: the (eval-mode, CPU) model; its weights are read when a graph is exported, and a change
            of the weights in place (EMA, ``load_state_dict``) makes the next call export anew.
        threads: ONNX Runtime's intra-op threads (1: batch-1 sampling is fastest on one).
        cache_dir: where exported graphs are kept (default :func:`onnx_cache_dir`).
    """

    def __init__(self, model: DiffusionModel, threads: int = 1, cache_dir: str | os.PathLike | None = None):
        self._ort = require_onnxruntime()
        self.model = model
        self.threads = threads
        self.cache_dir = Path(cache_dir) if cache_dir is not None else onnx_cache_dir()
        self._sessions: dict[tuple, Any] = {}
        self._key: tuple | None = None
        self._digest = ""
        #: seconds spent exporting graphs (0 when every graph came from the cache)
        self.export_s = 0.0

    def _weights_key(self) -> tuple:
        return tuple((id(p), p._version) for p in self.model.net.parameters())

    def _session(self, B: int, n: int, scheduler: DDIMScheduler) -> Any:
        key = self._weights_key()
        if key != self._key:  # new weights: new graphs
            self._sessions.clear()
            self._key, self._digest = key, _weights_digest(self.model)
        steps = tuple(int(k) for k in scheduler.timesteps)
        shape = (B, n, steps)
        sess = self._sessions.get(shape)
        if sess is None:
            sess = self._sessions[shape] = self._load(B, n, scheduler, steps)
        return sess

    def _load(self, B: int, n: int, scheduler: DDIMScheduler, steps: tuple[int, ...]) -> Any:
        ort = self._ort
        tag = hashlib.sha256(repr((self._digest, self.model.config.name, B, n, steps, torch.__version__,
                                   ort.__version__, OPSET)).encode()).hexdigest()[:16]
        path = self.cache_dir / f"{self.model.config.name}_B{B}_n{n}_s{len(steps)}_{tag}.onnx"
        if not path.is_file():
            t0 = time.perf_counter()
            self._export(B, n, scheduler, path)
            self.export_s += time.perf_counter() - t0
        so = ort.SessionOptions()
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def _export(self, B: int, n: int, scheduler: DDIMScheduler, path: Path) -> None:
        from .._atomic import atomic_path

        loop = _Loop(self.model, scheduler, B, n).eval()
        obs = torch.zeros((B,) + HISTORY_SHAPE)
        t_idx = torch.zeros(B, dtype=torch.long)
        x = torch.zeros(B * n, STEPS_PER_PHASE, N_JOINTS)
        with torch.inference_mode():
            loop(obs, t_idx, x)  # the schedule's coefficients and time caches, computed once: constants of the graph
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, torch.no_grad(), warnings.catch_warnings():
            # torch's TorchScript-based exporter (deprecated in favour of dynamo=True, which exports the same graph,
            # as fast at run time, but took 19 s for the transformer and 66 s for the U-Net here against 4 s);
            # its notes on constant folding and fixed shapes do not apply: every shape here is fixed
            warnings.simplefilter("ignore")
            torch.onnx.export(loop, (obs, t_idx, x), str(tmp), dynamo=False, opset_version=OPSET,
                              input_names=["obs_n", "t_idx", "x"], output_names=["x0"])

    def sample_normalized(self, obs_n: torch.Tensor, t_idx: torch.Tensor, x: torch.Tensor, B: int, n: int,
                          scheduler: DDIMScheduler) -> torch.Tensor:
        """The reverse diffusion of noise ``x`` (B n, 34, 7) given the normalised histories ``obs_n``
        (B, 34, 509) at steps ``t_idx`` (B,): (B n, 34, 7), as :func:`~hybrid_planner.policies.sampling.fast_sample`."""
        sess = self._session(B, n, scheduler)
        names = [i.name for i in sess.get_inputs()]  # the exporter drops inputs the graph does not read
        feed = {"obs_n": obs_n.to(torch.float32).numpy(), "t_idx": t_idx.to(torch.long).numpy(),
                "x": x.to(torch.float32).numpy()}
        out = sess.run(None, {k: v for k, v in feed.items() if k in names})[0]
        return torch.from_numpy(out)
