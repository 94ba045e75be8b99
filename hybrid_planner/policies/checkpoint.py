"""Checkpoints as safetensors + JSON: loading one runs no code (no pickle).

Shipped / exported model (a folder)::

    model.safetensors   the EMA network weights (float32)
    config.json         {"format", "name", "config", "normalizer": {"obs", "action"}, "training": {...},
                         "n_parameters", "weights_sha256"}

Resume state of a training run (one file, written atomically, so a kill at any moment leaves
either the previous or the new state): ``last.safetensors`` holds the model, EMA and AdamW tensors
(``model.*``, ``ema.*``, ``optim.<param>.<key>``) and the torch RNG states; its safetensors metadata
holds the JSON of everything else (config, normalisers, epoch, step, optimiser hyper-parameters,
learning-rate schedule, EMA step, loss history).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..errors import InputError
from ._deps import require_torch
from .config import PolicyConfig
from .normalizer import MinMaxNormalizer

__all__ = ["FORMAT", "TRAIN_FORMAT", "save_model", "load_model", "read_model_meta", "save_train_state",
           "load_train_state", "atomic_write_bytes", "atomic_write_json", "n_parameters"]

FORMAT = "hybrid_planner.policy/1"
TRAIN_FORMAT = "hybrid_planner.policy-train/1"
WEIGHTS, CONFIG = "model.safetensors", "config.json"


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    from .._atomic import atomic_open

    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_json(path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode())


def n_parameters(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def _tensors_bytes(tensors: dict, metadata: dict | None = None) -> bytes:
    from safetensors.torch import save

    return save({k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}, metadata=metadata)


def save_model(directory, model, training: dict | None = None) -> Path:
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


def read_model_meta(directory) -> dict:
    """The decoded ``config.json`` of a model folder (checked for format)."""
    path = Path(directory) / CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"no {CONFIG} in {str(directory)!r}")
    meta = json.loads(path.read_text())
    if meta.get("format") != FORMAT:
        raise InputError("checkpoint", f"{str(path)!r} is not a {FORMAT} file (format {meta.get('format')!r})")
    return meta


def load_model(directory, device="cpu", *, verify: bool = True):
    """(DiffusionModel in eval mode on ``device``, meta dict) from a model folder."""
    torch = require_torch()
    from safetensors.torch import load

    from .diffusion import DiffusionModel

    directory = Path(directory)
    meta = read_model_meta(directory)
    wpath = directory / WEIGHTS
    if not wpath.is_file():
        raise FileNotFoundError(f"no {WEIGHTS} in {str(directory)!r}")
    blob = wpath.read_bytes()
    if verify and meta.get("weights_sha256") and hashlib.sha256(blob).hexdigest() != meta["weights_sha256"]:
        raise InputError("checkpoint", f"{str(wpath)!r} does not match the sha256 recorded in {CONFIG}")
    config = PolicyConfig.from_dict(meta["config"])
    model = DiffusionModel(config, MinMaxNormalizer.from_dict(meta["normalizer"]["obs"]),
                           MinMaxNormalizer.from_dict(meta["normalizer"]["action"]))
    missing, unexpected = model.net.load_state_dict(load(blob), strict=False)
    if missing or unexpected:
        raise InputError("checkpoint", f"weights do not fit the config: missing {missing[:5]}, unexpected {unexpected[:5]}")
    return model.to(torch.device(device)).eval(), meta


# ---------------------------------------------------------------------------- training state
def save_train_state(path, *, model, ema, optimizer, lr_scheduler, generator, state: dict) -> None:
    """Write the full resume state of a run to one safetensors file, atomically."""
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
    })
    atomic_write_bytes(path, _tensors_bytes(tensors, {"state": json.dumps(meta)}))


def load_train_state(path) -> tuple[dict, dict]:
    """(tensors, state dict) of a resume file written by :func:`save_train_state`."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = json.loads(f.metadata()["state"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if meta.get("format") != TRAIN_FORMAT:
        raise InputError("resume", f"{str(path)!r} is not a {TRAIN_FORMAT} file")
    return tensors, meta
