"""Ray, the scale-out backend (optional extra ``cluster``): where tasks run, and how they are run.

* **Data generation** (``hybrid-planner data generate --backend ray``;
  :func:`hybrid_planner.datasets.generate.generate` with ``cluster=RayConfig(...)``): one chunk of
  attempts per task. A task computes the chunk and returns its arrays; the *driver* writes it
  atomically into the same resumable chunk store as the local backend (the workers need no shared
  folder, and a killed worker leaves nothing behind). Every attempt keeps its seed
  ``SeedSequence([seed, code, attempt])``, so the dataset's arrays are bit-identical to the local
  backend's.
* **Evaluation** (``hybrid-planner eval --backend ray``;
  :func:`hybrid_planner.evaluation.run.run_config` with ``cluster=``): one episode per task
  (:func:`map_tasks`); each worker builds its planner, PyBullet executor and metric checkers once
  per run (:func:`worker_cached`); the driver writes the same run file.

A worker that dies (SIGKILL, the out-of-memory killer, a lost node) has its task rerun by Ray
(``RayConfig.max_retries``; same seeds, same result); past the retries the run stops with
:class:`~hybrid_planner.errors.WorkerDiedError` (finished chunks are kept: the same command
resumes). An exception raised in a task is raised in the driver as itself.

``RayConfig()`` starts a local Ray with ``num_cpus`` (default: this machine's cores) and ends it
afterwards; ``address="auto"``, ``"HOST:PORT"`` or ``"ray://HOST:PORT"`` joins a running cluster,
checked with a TCP connection first (:class:`ClusterUnreachableError` within ``connect_timeout_s``
instead of Ray's long wait). Every node needs the same ``hybrid_planner`` installed. This module
imports only :mod:`hybrid_planner.errors` (and ``ray`` when a session starts). See docs/scale.md.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import ModuleType
from typing import Any, TypeVar

from .errors import InputError, OptionalDependencyError, OutOfRangeError

__all__ = ["BACKENDS", "RayConfig", "RaySession", "ClusterUnreachableError", "require_ray", "ray_available",
           "ray_session", "worker_cached", "remote", "fetch", "is_worker_loss", "cancel", "map_tasks",
           "add_backend_arguments", "ray_config_from_args"]

#: The backends of ``data generate`` / ``eval``: ``local`` (this machine's processes) or ``ray``.
BACKENDS = ("local", "ray")

_T = TypeVar("_T")


class ClusterUnreachableError(InputError):
    """The Ray cluster at ``address`` cannot be reached or joined (``field`` is ``"address"``)."""


def ray_available() -> bool:
    """Whether ``ray`` can be imported (without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):  # ValueError: sys.modules["ray"] is None (import blocked)
        return False


def require_ray() -> ModuleType:
    """The ``ray`` module, or :class:`~hybrid_planner.errors.OptionalDependencyError` naming the
    ``cluster`` extra (``pip install 'hybrid-planner[cluster]'``)."""
    try:
        import ray
    except ImportError:
        raise OptionalDependencyError("ray", "cluster") from None
    return ray


# ============================================================================ configuration
def _split_address(address: str) -> tuple[str, int] | None:
    """(host, port) of ``host:port`` / ``ray://host:port``; None for ``auto``. Raises InputError."""
    if address == "auto":
        return None
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise InputError("address", f"expected 'auto', 'HOST:PORT' or 'ray://HOST:PORT' (port 1-65535), "
                                    f"got {address!r}")
    return host, int(port)


@dataclass(frozen=True)
class RayConfig:
    """Where the Ray tasks run (validated on construction).

    Attributes:
        address: None: start a local Ray on this machine (shut down again afterwards); ``"auto"``:
            the cluster this machine belongs to (``ray start``); ``"HOST:PORT"``: the cluster whose
            head node's GCS listens there (``ray start --head --port PORT``, default 6379);
            ``"ray://HOST:PORT"``: Ray Client (port 10001).
        num_cpus: CPUs of the local Ray (>= 1; default: ``os.cpu_count()``); only without ``address``
            (a cluster has its own).
        connect_timeout_s: s, how long the TCP check of ``address`` waits before
            :class:`ClusterUnreachableError`.
        max_retries: times Ray reruns a task whose worker died (>= 0); then the run stops with
            :class:`~hybrid_planner.errors.WorkerDiedError`.
    """

    address: str | None = None
    num_cpus: int | None = None
    connect_timeout_s: float = 5.0
    max_retries: int = 3

    def __post_init__(self) -> None:
        if self.address is not None:
            if not isinstance(self.address, str):
                raise InputError("address", f"expected a string or None, got {type(self.address).__name__}")
            _split_address(self.address)
            if self.num_cpus is not None:
                raise InputError("num_cpus", "sets the CPUs of a local Ray only; a cluster at --address has its own "
                                             "(leave it out, or drop --address to start a local Ray)")
        if self.num_cpus is not None and (isinstance(self.num_cpus, bool) or not isinstance(self.num_cpus, int)
                                          or self.num_cpus < 1):
            raise OutOfRangeError("num_cpus", f"expected an integer >= 1 or None, got {self.num_cpus!r}")
        t = self.connect_timeout_s
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
            raise OutOfRangeError("connect_timeout_s", f"expected a finite number > 0, got {t!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise OutOfRangeError("max_retries", f"expected an integer >= 0, got {self.max_retries!r}")


def _check_reachable(address: str, timeout_s: float) -> None:
    """A TCP connection to ``address``'s head node, or :class:`ClusterUnreachableError`."""
    hp = _split_address(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=timeout_s):
            pass
    except OSError as exc:
        raise ClusterUnreachableError("address", f"no Ray cluster answers at {address!r} ({type(exc).__name__}: "
                                      f"{exc}; waited up to {timeout_s:g} s): start one with `ray start --head "
                                      f"--port {hp[1]}` there, or leave out --address to start a local Ray") from None


class RaySession:
    """A connection to Ray: starts a local Ray or joins ``config.address``; ends what it started.

    A Ray already initialised in this process (``ray.init`` called by the caller) is used as it is
    and left running."""

    def __init__(self, config: RayConfig | None = None):
        self.config = config or RayConfig()
        if not isinstance(self.config, RayConfig):
            raise InputError("cluster", f"expected a RayConfig, got {type(self.config).__name__}")
        self.ray = require_ray()
        self.started = False

    def __enter__(self) -> "RaySession":
        ray, cfg = self.ray, self.config
        if cfg.address is not None:  # also when Ray is up already: a wrong address is said, not ignored
            _check_reachable(cfg.address, cfg.connect_timeout_s)
        if ray.is_initialized():
            return self
        import logging

        opts = {"log_to_driver": False, "logging_level": logging.WARNING}
        try:
            if cfg.address is None:
                ray.init(num_cpus=cfg.num_cpus or os.cpu_count() or 1, include_dashboard=False, **opts)
            else:
                ray.init(address=cfg.address, **opts)
        except (ConnectionError, RuntimeError, TimeoutError, ValueError) as exc:
            where = f"the Ray cluster at {cfg.address!r}" if cfg.address else "a local Ray"
            raise ClusterUnreachableError("address", f"could not start or join {where} ({type(exc).__name__}: "
                                          f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
        self.started = True
        return self

    def __exit__(self, *exc: object) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False

    @property
    def cpus(self) -> int:
        """CPUs of the cluster (>= 1)."""
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def describe(self) -> dict:
        """What the run log records: the address (``local``) and the cluster's CPUs and nodes."""
        nodes = [n for n in self.ray.nodes() if n.get("Alive")]
        return {"address": self.config.address or "local", "cluster_cpus": self.cpus, "nodes": len(nodes)}


def ray_session(config: RayConfig | None = None) -> RaySession:
    """``with ray_session(RayConfig(...)) as session:`` (see :class:`RaySession`)."""
    return RaySession(config)


# ============================================================================ tasks
#: per worker process: slot -> (key, value); what a task builds once and later tasks of the same run reuse
_WORKER_CACHE: dict[str, tuple[str, Any]] = {}


def worker_cached(slot: str, key: str, build: Callable[[], _T]) -> _T:
    """On a Ray worker: the value built by ``build()`` for ``key`` in ``slot``, built once per worker
    process (a new key replaces, and ``close()`` s, the old value)."""
    old = _WORKER_CACHE.get(slot)
    if old is not None and old[0] == key:
        return old[1]
    if old is not None and hasattr(old[1], "close"):
        old[1].close()
    value = build()
    _WORKER_CACHE[slot] = (key, value)
    return value


def remote(session: "RaySession", fn: Callable[..., Any]) -> Any:
    """``fn`` as a Ray task of one CPU, retried ``session.config.max_retries`` times when its worker dies."""
    return session.ray.remote(num_cpus=1, max_retries=session.config.max_retries)(fn)


def fetch(session: "RaySession", ref: Any) -> Any:
    """``ray.get(ref)``; an exception the task raised is raised as itself (not wrapped in
    ``RayTaskError``). A lost worker or node raises ``ray.exceptions.RayError`` (see :func:`is_worker_loss`)."""
    ray = session.ray
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise


def is_worker_loss(session: "RaySession", exc: BaseException) -> bool:
    """Whether ``exc`` (from :func:`fetch`) says the task's worker or node was lost, past its retries."""
    return isinstance(exc, session.ray.exceptions.RayError) and not isinstance(exc, session.ray.exceptions.RayTaskError)


def cancel(session: "RaySession", refs: Iterable[Any]) -> None:
    """Cancel tasks (ending their workers); those already finished or gone are skipped."""
    for ref in list(refs):
        try:
            session.ray.cancel(ref, force=True)
        except Exception:  # noqa: BLE001 — already finished or gone
            pass


def first_line(exc: BaseException) -> str:
    """``Type: first line of the message`` (what a worker-death error quotes)."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0][:300]}" if text else type(exc).__name__


def map_tasks(session: "RaySession", fn: Callable[..., _T], items: list, *, shared: tuple = (),
              label: Callable[[int], str] = str, progress: Callable[[int, int], object] | None = None) -> list[_T]:
    """``[fn(*shared, item) for item in items]`` as Ray tasks (one CPU each), in order.

    ``shared`` values are put in the object store once. ``label(i)`` names item ``i`` in errors;
    ``progress(done, total)`` is called after each finished task. A task's exception is raised as
    itself; a worker lost past its retries raises :class:`~hybrid_planner.errors.WorkerDiedError`
    (``field`` ``"backend"``, ``task`` its label, ``lost`` the unfinished ones). Unfinished tasks are
    cancelled when this returns or raises."""
    from .errors import WorkerDiedError

    ray = session.ray
    task = remote(session, fn)
    refs = [ray.put(v) for v in shared]
    pending = {task.remote(*refs, item): i for i, item in enumerate(items)}
    results: list[Any] = [None] * len(items)
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    results[i] = fetch(session, ref)
                except Exception as exc:
                    if not is_worker_loss(session, exc):
                        raise
                    lost = tuple(label(j) for j in sorted({i, *pending.values()}))
                    raise WorkerDiedError(
                        f"a Ray worker died while running {label(i)} ({first_line(exc)}) and Ray's "
                        f"{session.config.max_retries} retries did not finish it; the other tasks were cancelled "
                        "and nothing was written: run the same command again", field="backend", task=label(i),
                        lost=lost) from None
                if progress is not None:
                    progress(len(items) - len(pending), len(items))
    finally:
        cancel(session, pending)
    return results


# ============================================================================ command line
def backend_arg(text: str) -> str:
    """``--backend``: ``local`` or ``ray`` (ray must be installed: else argparse's usage error)."""
    if text not in BACKENDS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(BACKENDS)}, got {text!r}")
    if text == "ray" and not ray_available():
        raise argparse.ArgumentTypeError("ray is not installed: pip install 'hybrid-planner[cluster]' "
                                         "(or pip install ray)")
    return text


def address_arg(text: str) -> str:
    """``--address``: ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``."""
    try:
        _split_address(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None
    return text


def _positive_int(text: str) -> int:
    """``--num-cpus``: an integer >= 1 (argparse's usage error otherwise)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {v}")
    return v


def add_backend_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--backend``, ``--address``, ``--num-cpus`` (``what``: the unit of a task, for the help)."""
    parser.add_argument("--backend", type=backend_arg, default="local", metavar="{local,ray}",
                        help=f"local (this machine's processes, default) or ray (one {what} per Ray task; needs the "
                             "cluster extra; docs/scale.md)")
    parser.add_argument("--address", type=address_arg, default=None,
                        help="with --backend ray: the running cluster to join (auto, HOST:PORT or ray://HOST:PORT); "
                             "default: start a local Ray")
    parser.add_argument("--num-cpus", type=_positive_int, default=None, metavar="N",
                        help="with --backend ray and no --address: CPUs of the local Ray (default: this machine's)")


def ray_config_from_args(args: argparse.Namespace) -> RayConfig | None:
    """The :class:`RayConfig` of ``--backend ray`` (None for ``local``); InputError naming the option
    for ``--address`` / ``--num-cpus`` without ``--backend ray``."""
    if args.backend != "ray":
        for opt, value in (("--address", args.address), ("--num-cpus", args.num_cpus)):
            if value is not None:
                raise InputError(opt, "goes with --backend ray")
        return None
    if args.address is not None and args.num_cpus is not None:
        raise InputError("--num-cpus", "sets the CPUs of a local Ray only; a cluster at --address has its own")
    return RayConfig(address=args.address, num_cpus=args.num_cpus)

