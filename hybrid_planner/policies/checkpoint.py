"""Checkpoints as safetensors + JSON: loading one runs no code (no pickle).

Shipped / exported model (a folder)::

    model.safetensors   the EMA network weights (float32)
    config.json         {"format", "name", "config", "normalizer": {"obs", "action"}, "training": {...},
                         "n_parameters", "weights_sha256"}

Resume state of a training run (one file, written atomically, so a kill at any moment leaves
either the previous or the new state): ``last.safetensors`` holds the model, EMA and AdamW tensors
(``model.*``, ``ema.*``, ``optim.<param>.<key>``) and the torch RNG states; its safetensors metadata
holds the JSON of everything else (config, normalisers, epoch, step, optimiser hyper-parameters,
learning-rate schedule, the EMA's scalar state — diffusers ``EMAModel.state_dict()`` without its
tensors, see :mod:`.ema` — and the loss history).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import FileFormatError, MissingFileError
from ._deps import require_torch
from .config import PolicyConfig
from .normalizer import MinMaxNormalizer

if TYPE_CHECKING:
    import torch

    from .diffusion import DiffusionModel
    from .ema import EMA

__all__ = ["FORMAT", "TRAIN_FORMAT", "save_model", "load_model", "read_model_meta", "save_train_state",
           "load_train_state", "atomic_write_bytes", "atomic_write_json", "n_parameters"]

FORMAT = "hybrid_planner.policy/1"
TRAIN_FORMAT = "hybrid_planner.policy-train/1"
WEIGHTS, CONFIG = "model.safetensors", "config.json"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    from .._atomic import atomic_open

    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_json(path: str | os.PathLike, obj: object) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode())


def n_parameters(module: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def _tensors_bytes(tensors: dict, metadata: dict | None = None) -> bytes:
    from safetensors.torch import save

    return save({k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}, metadata=metadata)


def save_model(directory: str | os.PathLike, model: DiffusionModel, training: dict | None = None) -> Path:
    """Export a :class:`~hybrid_planner.policies.diffusion.DiffusionModel` (its current weights:
    pass the EMA copy) as ``model.safetensors`` + ``config.json`` into ``directory``."""
    directory = Path(directory)
    blob = _tensors_bytes(model.net.state_dict(), {"format": FORMAT})
    atomic_write_bytes(directory / WEIGHTS, blob)
    meta = {
        "format": FORMAT,
        "name": model.config.name,
        "config": model.config.to_dict(),
        "normalizer": {"obs": model.obs_normalizer.to_dict(), "action": model.action_normalizer.to_dict()},
        "training": training or {},
        "n_parameters": n_parameters(model.net),
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
    }
    atomic_write_json(directory / CONFIG, meta)
    return directory


def _read_json(path: Path, field: str) -> dict:
    """The JSON object in ``path``; :class:`FileFormatError` naming the file for anything else."""
    if not path.is_file():
        raise MissingFileError(field, path, "no such file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(field, path, f"is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise FileFormatError(field, path, f"cannot be read ({exc.strerror or exc})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(field, path, f"is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}): "
                                           "truncated or edited?") from None
    if not isinstance(obj, dict):
        raise FileFormatError(field, path, f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _require(meta: dict, keys, field: str, path: Path) -> None:
    missing = [k for k in keys if k not in meta]
    if missing:
        raise FileFormatError(field, path, f"lacks the key(s) {', '.join(map(repr, missing))}")


def read_model_meta(directory: str | os.PathLike) -> dict:
    """The decoded ``config.json`` of a model folder, checked for format and required keys.

    Raises :class:`~hybrid_planner.errors.FileFormatError` naming the file (``MissingFileError``
    when it is absent): not JSON, another format, or missing keys — among them ``weights_sha256``:
    every checkpoint records the sha256 of its weights and every load checks it (the four shipped
    checkpoints record it).
    """
    path = Path(directory) / CONFIG
    meta = _read_json(path, "checkpoint")
    if meta.get("format") != FORMAT:
        raise FileFormatError("checkpoint", path, f"is not a {FORMAT} file (format {meta.get('format')!r})")
    _require(meta, ("name", "config", "normalizer", "weights_sha256"), "checkpoint", path)
    norm = meta["normalizer"]
    if not isinstance(norm, dict) or not {"obs", "action"} <= set(norm):
        raise FileFormatError("checkpoint", path, "its 'normalizer' must hold 'obs' and 'action'")
    sha = meta["weights_sha256"]
    if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise FileFormatError("checkpoint", path, f"its 'weights_sha256' is not a sha256 hex digest: {sha!r}")
    return meta


def load_model(directory: str | os.PathLike, device: str | torch.device = "cpu", *,
               verify: bool = True) -> tuple[DiffusionModel, dict]:
    """(DiffusionModel in eval mode on ``device``, meta dict) from a model folder.

    The weights' sha256 is always recorded (:func:`save_model`) and checked here unless
    ``verify=False``. Every damaged or foreign file raises
    :class:`~hybrid_planner.errors.FileFormatError` naming the file and what is wrong (truncated,
    edited, not safetensors / JSON, missing keys, weights that do not fit the config);
    ``device`` not on this machine raises :class:`~hybrid_planner.errors.DeviceUnavailableError`.
    """
    require_torch()
    from safetensors import SafetensorError
    from safetensors.torch import load

    from ._deps import resolve_device
    from .diffusion import DiffusionModel

    dev = resolve_device(device)
    directory = Path(directory)
    meta = read_model_meta(directory)
    cpath = directory / CONFIG
    wpath = directory / WEIGHTS
    if not wpath.is_file():
        raise MissingFileError("checkpoint", wpath, "no such file")
    blob = wpath.read_bytes()
    if verify and hashlib.sha256(blob).hexdigest() != meta["weights_sha256"]:
        raise FileFormatError("checkpoint", wpath, f"does not match the weights_sha256 recorded in {CONFIG} "
                                                   f"(damaged, truncated or edited; {len(blob)} bytes)")
    try:
        config = PolicyConfig.from_dict(meta["config"])
        obs_norm = MinMaxNormalizer.from_dict(meta["normalizer"]["obs"])
        act_norm = MinMaxNormalizer.from_dict(meta["normalizer"]["action"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise FileFormatError("checkpoint", cpath, f"holds an invalid config or normaliser ({type(exc).__name__}: "
                                                   f"{exc})") from None
    try:
        tensors = load(blob)
    except (SafetensorError, ValueError, OSError) as exc:
        raise FileFormatError("checkpoint", wpath, f"is not a readable safetensors file ({exc})") from None
    try:
        model = DiffusionModel(config, obs_norm, act_norm)
        missing, unexpected = model.net.load_state_dict(tensors, strict=False)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise FileFormatError("checkpoint", wpath, f"weights do not fit the config in {CONFIG} "
                                                   f"({str(exc).splitlines()[0][:300]}...)") from None
    if missing or unexpected:
        raise FileFormatError("checkpoint", wpath, f"weights do not fit the config in {CONFIG}: missing "
                                                   f"{missing[:5]}, unexpected {unexpected[:5]}")
    return model.to(dev).eval(), meta


# ---------------------------------------------------------------------------- training state
def _tensors_digest(tensors: dict) -> str:
    """sha256 over the tensors (names, dtypes, shapes and bytes, in name order)."""
    torch = require_torch()
    h = hashlib.sha256()
    for k in sorted(tensors):
        v = tensors[k].detach().to("cpu").contiguous()
        h.update(f"{k}|{v.dtype}|{tuple(v.shape)}|".encode())
        h.update(v.reshape(-1).view(torch.uint8).numpy().tobytes() if v.numel() else b"")
    return h.hexdigest()


#: What a resume file's JSON must hold (see :func:`save_train_state`).
TRAIN_STATE_KEYS = ("config", "normalizer", "optim_param_groups", "lr_scheduler", "ema", "epoch", "step",
                    "train_time_s", "history")


def save_train_state(path: str | os.PathLike, *, model: DiffusionModel, ema: EMA[DiffusionModel],
                     optimizer: torch.optim.Optimizer,
                     lr_scheduler: torch.optim.lr_scheduler.LRScheduler, generator: torch.Generator,
                     state: dict) -> None:
    """Write the full resume state of a run to one safetensors file, atomically (with the sha256 of
    its tensors in the metadata, checked by :func:`load_train_state`)."""
    torch = require_torch()
    tensors = {f"model.{k}": v for k, v in model.net.state_dict().items()}
    tensors.update({f"ema.{k}": v for k, v in ema.model.net.state_dict().items()})
    opt = optimizer.state_dict()
    for pid, st in opt["state"].items():
        for key, val in st.items():
            tensors[f"optim.{pid}.{key}"] = val if torch.is_tensor(val) else torch.tensor(val)
    tensors["rng.torch"] = torch.get_rng_state()
    tensors["rng.generator"] = generator.get_state()
    meta = dict(state)
    meta.update({
        "format": TRAIN_FORMAT,
        "config": model.config.to_dict(),
        "normalizer": {"obs": model.obs_normalizer.to_dict(), "action": model.action_normalizer.to_dict()},
        "optim_param_groups": opt["param_groups"],
        "lr_scheduler": {k: v for k, v in lr_scheduler.state_dict().items() if k != "lr_lambdas"},
        "ema": ema.state_dict(),
        "tensors_sha256": _tensors_digest(tensors),
    })
    atomic_write_bytes(path, _tensors_bytes(tensors, {"state": json.dumps(meta)}))


def load_train_state(path: str | os.PathLike) -> tuple[dict, dict]:
    """(tensors, state dict) of a resume file written by :func:`save_train_state`.

    Raises :class:`~hybrid_planner.errors.FileFormatError` naming the file when it is truncated,
    damaged (its tensors' sha256, when recorded, does not match), not a resume file, or lacks a key.
    """
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise MissingFileError("resume", path, "no such file")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("state")
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise FileFormatError("resume", path, f"is not a readable safetensors file ({exc}): truncated or "
                                              "damaged? delete it or pass --no-resume") from None
    if raw is None:
        raise FileFormatError("resume", path, f"is not a {TRAIN_FORMAT} file (no 'state' metadata)")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise FileFormatError("resume", path, f"its 'state' metadata is not valid JSON ({exc.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != TRAIN_FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise FileFormatError("resume", path, f"is not a {TRAIN_FORMAT} file (format {fmt!r})")
    _require(meta, TRAIN_STATE_KEYS, "resume", path)
    need = ["rng.torch", "rng.generator"]
    missing = [k for k in need if k not in tensors]
    if missing or not any(k.startswith("model.") for k in tensors) or not any(k.startswith("ema.") for k in tensors):
        raise FileFormatError("resume", path, f"lacks tensors (model.*, ema.*, rng.torch, rng.generator; missing "
                                              f"{missing or 'model.* / ema.*'})")
    if "tensors_sha256" in meta and _tensors_digest(tensors) != meta["tensors_sha256"]:
        raise FileFormatError("resume", path, "its tensors do not match the sha256 recorded in it (damaged or edited)")
    return tensors, meta
