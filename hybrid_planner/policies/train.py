"""Training loop of the diffusion policies: seeded, resumable, the same code on CPU and CUDA.

One run (:func:`train`) writes into ``out_dir``:

``last.safetensors``
    The resume state (model, EMA, AdamW, LR schedule, RNG states, loss history), written
    atomically after every ``checkpoint_every`` epochs; a killed run started again with the same
    arguments continues from it and ends with the same weights as an uninterrupted run (on the
    same device and thread count).
``model.safetensors`` + ``config.json``
    The EMA weights with config, normalisers and training facts: the shippable model folder
    (:func:`hybrid_planner.policies.load_policy` with ``path=``).
``history.json``, ``loss.png``, ``eval.png``
    Per-epoch training / evaluation losses and the periodic reverse-diffusion evaluations
    (final end-effector distance and angle, smoothness; thesis figures 4.1-4.3).

Each epoch visits every (training phase, step t) pair once; batches are masked on the fly
(:class:`~hybrid_planner.policies.data.PhaseBatcher`). AdamW with linear warm-up and a cosine
decay (diffusers' ``get_cosine_schedule_with_warmup``), gradient clipping, EMA after every step.

``train(..., distributed=True)`` is the same loop data-parallel over the processes ``torchrun``
starts (:mod:`hybrid_planner.policies.distributed`: ``batch_size`` is the global batch, a
DistributedSampler with the seed splits each epoch, rank 0 writes the same files).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import FileFormatError, InputError
from ..robot.limits import CUROBO_JERK, DT, STEPS_PER_PHASE
from ._deps import require_diffusers, require_torch
from .actions import decode_actions, encode_actions
from .config import PolicyConfig
from .data import PhaseBatcher, PhaseSet
from .normalizer import MinMaxNormalizer

if TYPE_CHECKING:
    import torch

    from .diffusion import DiffusionModel
    from .distributed import DistContext
else:
    torch = require_torch()

__all__ = ["TrainResult", "fit_normalizers", "train", "evaluate_rollouts", "eval_steps", "RESUME_FILE"]

RESUME_FILE = "last.safetensors"
#: Fields of TrainConfig that may differ when resuming (they do not change the maths).
_RESUMABLE_CHANGES = ("num_threads", "max_minutes", "eval_every", "eval_phases", "eval_steps", "checkpoint_every")


@dataclass(frozen=True)
class TrainResult:
    """What a :func:`train` call did.

    Attributes:
        out_dir: the run folder.  status: ``completed`` or ``time_limit``.
        epochs_done: epochs finished in total (including before a resume).  steps: optimiser steps.
        resumed_from_epoch: the epoch the run resumed after (None: a fresh run).
        wall_time_s: this call's wall time.  train_time_s: training time summed over all calls.
        seconds_per_epoch: mean over this call's epochs.
        train_loss, eval_loss: the last epoch's.  last_eval: the last reverse-diffusion evaluation.
        n_parameters: of the network.
    """

    out_dir: Path
    status: str
    epochs_done: int
    steps: int
    resumed_from_epoch: int | None
    wall_time_s: float
    train_time_s: float
    seconds_per_epoch: float
    train_loss: float
    eval_loss: float | None
    last_eval: dict | None = field(repr=False)
    n_parameters: int = 0


def fit_normalizers(train_set: PhaseSet, space: str, rotation: str = "world") -> tuple[MinMaxNormalizer, MinMaxNormalizer]:
    """(observation (509,), action (7,)) min/max normalisers of the training phases (every row is
    seen at some step, so the observation fit uses all 34 rows of each phase). The action
    normaliser is fitted in the network's coordinates (:func:`~hybrid_planner.policies.actions.encode_actions`)."""
    return (MinMaxNormalizer.fit(train_set.rows(np.float64), "observation"),
            MinMaxNormalizer.fit(encode_actions(train_set.actions(space), space, rotation), "actions"))


def eval_steps(n: int) -> np.ndarray:
    """``n`` observation steps spread over the executor's replanning steps 0, 8, ..., 32 (0 first)."""
    return np.unique(np.round(np.linspace(0, 32, n) / 8.0).astype(int) * 8) if n > 1 else np.array([0])


def _device(device: str | torch.device) -> torch.device:
    from ._deps import resolve_device

    return resolve_device(device)


def _tensors(phases: PhaseSet, model, device):
    rows = torch.from_numpy(phases.rows(np.float64))
    rows_n = ((rows - model.obs_mid.cpu()) / model.obs_half.cpu()).float().to(device)
    cfg = model.config
    act = torch.from_numpy(encode_actions(phases.actions(cfg.space), cfg.space, cfg.rotation))
    act_n = ((act - model.act_mid.cpu().double()) / model.act_half.cpu().double()).float().to(device)
    return rows_n, act_n


# ---------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate_rollouts(model: DiffusionModel, phases: PhaseSet, *, steps: Iterable[int] = (0,), n_phases: int = 0,
                      seed: int = 0, rows_n: torch.Tensor | None = None, batch_size: int = 256) -> dict:
    """Full reverse diffusion (DDIM, the config's steps) for eval phases at observation steps ``steps``.

    Open loop on ground-truth histories. Per step t (and overall): the final end-effector position
    error (cm) and angle (deg) against the phase target (joint models: FK of the last joints;
    Cartesian: the last predicted pose), the error to the expert trajectory (joints: rad RMS;
    Cartesian: cm RMS), and smoothness of the predicted trajectory (joint models: |jerk| in rad/s^3
    and the fraction of jerk entries above cuRobo's 500 rad/s^3; Cartesian: end-effector |jerk| in m/s^3).
    """
    from ..robot import load_panda
    from ..robot.pose import pose_error
    from ..smoothness import finite_differences

    model.eval()
    device = model.obs_mid.device
    P = len(phases)
    idx = np.random.default_rng(seed).permutation(P)[: (n_phases or P)]
    if rows_n is None:
        rows_n, _ = _tensors(phases.subset(idx), model, device)
        sel = torch.arange(len(idx), device=device)
    else:
        sel = torch.as_tensor(idx, device=device)
    batcher = PhaseBatcher(rows_n, rows_n[:, :, :7], batch_size)
    robot = load_panda()
    gen = torch.Generator().manual_seed(seed)
    out: dict[str, Any] = {"steps": {}, "n_phases": int(len(idx))}
    allp, alla, allj = [], [], []
    for t in steps:
        preds = []
        for i in range(0, len(idx), batch_size):
            p = sel[i:i + batch_size]
            tt = torch.full((len(p),), int(t), dtype=torch.long, device=device)
            obs, tt, _ = batcher.batch(p, tt)
            x = model.sample_normalized(obs, tt, 1, gen)[:, 0]
            preds.append(model.unnormalize_action(x).double().cpu().numpy())
        pred = decode_actions(np.concatenate(preds), model.config.space, model.config.rotation)
        truth = phases.actions(model.config.space)[idx]
        target = phases.target[idx]
        if model.config.space == "joint":
            final = robot.ee_pose(pred[:, -1], check_limits=False)
            traj_err = np.sqrt(np.mean((pred - truth) ** 2, axis=(1, 2)))
            jerk = np.stack([np.abs(finite_differences(q, DT)[2]) for q in pred])
            smooth = {"mean_abs_jerk": float(jerk.mean()), "max_abs_jerk": float(jerk.max()),
                      "frac_jerk_over_curobo": float(np.mean(jerk > CUROBO_JERK)), "unit": "rad/s^3"}
            traj_unit = "rad"
        else:
            final = pred[:, -1]
            traj_err = 100.0 * np.sqrt(np.mean(np.sum((pred[..., :3] - truth[..., :3]) ** 2, axis=-1), axis=1))
            jerk = np.abs(np.diff(pred[..., :3], 3, axis=1) / DT**3)
            smooth = {"mean_abs_jerk": float(jerk.mean()), "max_abs_jerk": float(jerk.max()), "unit": "m/s^3 (end effector)"}
            traj_unit = "cm"
        pos, ang = pose_error(final, target)
        allp.append(pos)
        alla.append(ang)
        allj.append(traj_err)
        out["steps"][str(int(t))] = {
            "final_pos_cm_mean": float(100 * pos.mean()), "final_pos_cm_median": float(100 * np.median(pos)),
            "final_ang_deg_mean": float(np.degrees(ang.mean())), "final_ang_deg_median": float(np.degrees(np.median(ang))),
            "traj_rmse_mean": float(traj_err.mean()), "traj_rmse_unit": traj_unit, "smoothness": smooth,
        }
    pos, ang = np.concatenate(allp), np.concatenate(alla)
    out.update({"final_pos_cm_mean": float(100 * pos.mean()), "final_pos_cm_median": float(100 * np.median(pos)),
                "final_ang_deg_mean": float(np.degrees(ang.mean())), "final_ang_deg_median": float(np.degrees(np.median(ang))),
                "traj_rmse_mean": float(np.concatenate(allj).mean())})
    return out


@torch.no_grad()
def _eval_loss(model, rows_n, act_n, idx_p, idx_t, seed: int, batch_size: int) -> float:
    model.eval()
    batcher = PhaseBatcher(rows_n, act_n, batch_size)
    gen = torch.Generator().manual_seed(seed)
    total, count = 0.0, 0
    for i in range(0, len(idx_p), batch_size):
        obs, t, act = batcher.batch(idx_p[i:i + batch_size], idx_t[i:i + batch_size])
        total += float(model.loss(obs, t, act, gen)) * len(t)
        count += len(t)
    return total / max(count, 1)


# ---------------------------------------------------------------------------- plots
def _plot(history: dict, out_dir: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plots are optional (the 'plot' extra); the JSON always exists
        return
    import io

    from .checkpoint import atomic_write_bytes

    ep = [e["epoch"] for e in history["epochs"]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(ep, [e["train_loss"] for e in history["epochs"]], label="train")
    ev = [(e["epoch"], e["eval_loss"]) for e in history["epochs"] if e.get("eval_loss") is not None]
    if ev:
        ax.semilogy(*zip(*ev), label="eval")
    ax.set_xlabel("epoch")
    ax.set_ylabel("noise MSE")
    ax.set_title(history["name"])
    ax.legend()
    ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(out_dir / "loss.png", buf.getvalue())
    if history["evals"]:
        fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
        e = [v["epoch"] for v in history["evals"]]
        axes[0].plot(e, [v["final_pos_cm_median"] for v in history["evals"]], marker="o")
        axes[0].set_ylabel("final position error, median (cm)")
        axes[1].plot(e, [v["final_ang_deg_median"] for v in history["evals"]], marker="o")
        axes[1].set_ylabel("final angle error, median (deg)")
        steps0 = [v["steps"][sorted(v["steps"], key=int)[0]]["smoothness"]["mean_abs_jerk"] for v in history["evals"]]
        axes[2].plot(e, steps0, marker="o")
        axes[2].set_ylabel("mean |jerk| at t = 0")
        for a in axes:
            a.set_xlabel("epoch")
            a.grid(alpha=0.3)
        fig.suptitle(f"{history['name']}: reverse diffusion on the eval split")
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        atomic_write_bytes(out_dir / "eval.png", buf.getvalue())


# ---------------------------------------------------------------------------- training
def _check_resume_config(saved: dict, config: PolicyConfig) -> None:
    a = dict(saved)
    b = config.to_dict()
    ta, tb = dict(a.pop("train")), dict(b.pop("train"))
    for k in _RESUMABLE_CHANGES:
        ta.pop(k, None), tb.pop(k, None)
    if a != b or ta != tb:
        diff = sorted({k for k in set(a) | set(b) if a.get(k) != b.get(k)} | {f"train.{k}" for k in set(ta) | set(tb) if ta.get(k) != tb.get(k)})
        raise InputError("resume", f"the run folder holds a run with a different config (differs in {diff}); "
                                   "use another --out or pass resume=False / --no-resume to start over")


def _restore(tensors, state, model, ema, optimizer, lr_sched, gen, dev):
    """Load a resume file's tensors and state into a fresh run; (epoch0, step, train_time, history, resumed_from)."""
    model.net.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    ema.model.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")})
    ema.load_state_dict(state["ema"])
    opt_state = {"state": {}, "param_groups": state["optim_param_groups"]}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, key = k.split(".", 2)
            opt_state["state"].setdefault(int(pid), {})[key] = v.to(dev) if key != "step" else v
    optimizer.load_state_dict(opt_state)
    lr_sched.load_state_dict({**state["lr_scheduler"], "lr_lambdas": [None] * len(optimizer.param_groups)})
    torch.set_rng_state(tensors["rng.torch"])
    gen.set_state(tensors["rng.generator"])
    if dev.type == "cuda" and "rng.cuda" in tensors:
        torch.cuda.set_rng_state(tensors["rng.cuda"])
    epoch0, step, train_time = int(state["epoch"]), int(state["step"]), float(state["train_time_s"])
    history = state["history"]
    if not isinstance(history, dict) or not isinstance(history.get("epochs"), list) \
            or not isinstance(history.get("evals"), list):
        raise ValueError("its 'history' lacks the 'epochs' / 'evals' lists")
    resumed_from = epoch0
    return epoch0, step, train_time, history, resumed_from


def _check_resume_world(state: dict, path: Path, world_size: int) -> None:
    """A resume file continues exactly only with the world size that wrote it (1: one process)."""
    saved = state.get("distributed", {}).get("world_size", 1) if isinstance(state.get("distributed", {}), dict) else 1
    if saved != world_size:
        raise InputError("resume", f"{str(path)!r} was written by a run of {saved} process(es), this one has "
                                   f"{world_size}: resume with the same torchrun --nproc_per_node (1: without "
                                   "--distributed), or use another --out / --no-resume")


def _rank_batches(batcher: PhaseBatcher, dctx: DistContext, seed: int, epoch: int,
                  batch: int) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """This rank's batches of ``epoch`` (:func:`~hybrid_planner.policies.distributed.epoch_indices`)."""
    from . import distributed as dd

    idx = dd.epoch_indices(batcher.n_samples, dctx, seed, epoch, device=batcher.rows_n.device)
    for i in range(0, len(idx), batch):
        j = idx[i:i + batch]
        yield batcher.batch(j // STEPS_PER_PHASE, j % STEPS_PER_PHASE)


def train(config: PolicyConfig, train_set: PhaseSet, eval_set: PhaseSet | None, out_dir: str | os.PathLike, *,
          device: str | torch.device = "cpu", resume: bool = True, progress: bool = True,
          log: Callable[[str], object] = print, stop_after_epochs: int | None = None,
          distributed: bool = False) -> TrainResult:
    """Train (or resume training) one policy; see the module docstring for what is written.

    Args:
        config: the policy config (its ``train`` part sets epochs, batch size, LR, seed, ...).
        train_set, eval_set: per-phase data of the two splits (``eval_set`` None: no evaluation).
        out_dir: the run folder.
        device: ``"cpu"`` or ``"cuda"`` (same code; the initial noise is drawn on the CPU generator).
        resume: continue from ``out_dir/last.safetensors`` if it exists.
        progress: show a tqdm progress bar.
        log: a print-like function for one line per epoch.
        stop_after_epochs: end this call after that many epochs (for tests; the run stays resumable).
        distributed: one process of a torch.distributed group (``torchrun``; the group must be
            initialised, see :func:`~hybrid_planner.policies.distributed.init_process_group`): DDP
            over the processes, ``batch_size`` the global batch (``batch_size / world_size`` per
            process), rank 0 logs and writes; resumable with the same world size.
    """
    diffusers = require_diffusers()
    from .checkpoint import atomic_write_json, load_train_state, n_parameters, save_model, save_train_state
    from .diffusion import DiffusionModel
    from .ema import EMA

    t_start = time.perf_counter()
    tc = config.train
    dev = _device(device)
    dctx = None
    if distributed:
        from . import distributed as dd

        dctx = dd.current_context()
        per_rank = dd.per_rank_batch(tc.batch_size, dctx.world_size)
        if not dctx.is_main:  # rank 0 logs and shows progress
            progress, log = False, (lambda *a, **k: None)
    if tc.num_threads:
        torch.set_num_threads(tc.num_threads)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    resume_path = out_dir / RESUME_FILE
    state = None
    if resume and resume_path.is_file():
        tensors, state = load_train_state(resume_path)
        if not isinstance(state["config"], dict) or not isinstance(state["config"].get("train"), dict):
            raise FileFormatError("resume", resume_path, "its 'config' is not a policy config (no 'train' part)")
        _check_resume_config(state["config"], config)
        _check_resume_world(state, resume_path, dctx.world_size if dctx is not None else 1)
        try:
            obs_norm = MinMaxNormalizer.from_dict(state["normalizer"]["obs"])
            act_norm = MinMaxNormalizer.from_dict(state["normalizer"]["action"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise FileFormatError("resume", resume_path, f"holds invalid normalisers ({type(exc).__name__}: {exc})") from None
    else:
        obs_norm, act_norm = fit_normalizers(train_set, config.space, config.rotation)

    torch.manual_seed(tc.seed)
    model = DiffusionModel(config, obs_norm, act_norm).to(dev)
    ema = EMA(model, tc.ema_decay, tc.ema_power, tc.ema_inv_gamma)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay)
    rows_n, act_n = _tensors(train_set, model, dev)
    if dctx is None:
        batcher = PhaseBatcher(rows_n, act_n, tc.batch_size)
        steps_per_epoch = len(batcher)
    else:
        batcher = PhaseBatcher(rows_n, act_n, per_rank)
        steps_per_epoch = dd.steps_per_epoch(batcher.n_samples, dctx, per_rank)
        ddp = dd.wrap(model, dev)
    total_steps = steps_per_epoch * tc.epochs
    lr_sched = diffusers.optimization.get_cosine_schedule_with_warmup(optimizer, min(tc.warmup_steps, total_steps // 2), total_steps)
    gen = torch.Generator().manual_seed(tc.seed + 1)

    ev = None
    if eval_set is not None:
        ev_rows, ev_act = _tensors(eval_set, model, dev)
        g = np.random.default_rng(tc.seed + 2)
        n_ev = min(2048, len(eval_set) * STEPS_PER_PHASE)
        flat = g.choice(len(eval_set) * STEPS_PER_PHASE, n_ev, replace=False)
        ev = (ev_rows, ev_act, torch.as_tensor(flat // STEPS_PER_PHASE, device=dev), torch.as_tensor(flat % STEPS_PER_PHASE, device=dev))

    history: dict[str, Any] = {"name": config.name, "epochs": [], "evals": [], "steps_per_epoch": steps_per_epoch,
               "n_parameters": n_parameters(model.net), "train_phases": len(train_set),
               "eval_phases": len(eval_set) if eval_set is not None else 0, "device": str(dev),
               "threads": torch.get_num_threads()}
    if dctx is not None:
        history["distributed"] = {**dctx.to_dict(), "global_batch": tc.batch_size, "per_rank_batch": per_rank}
    epoch0, step, train_time, resumed_from = 0, 0, 0.0, None
    if state is not None:
        try:
            epoch0, step, train_time, history, resumed_from = _restore(
                tensors, state, model, ema, optimizer, lr_sched, gen, dev)
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as exc:
            raise FileFormatError("resume", resume_path, f"cannot be restored into this run ({type(exc).__name__}: "
                                                         f"{str(exc).splitlines()[0][:300] if str(exc) else ''}); "
                                                         "delete it or pass --no-resume") from None
        log(f"resuming {config.name} after epoch {epoch0} (step {step}) from {resume_path}")

    def facts(epoch):
        last_eval = history["evals"][-1] if history["evals"] else None
        return {"epochs": epoch, "steps": step, "train_time_s": round(train_time, 1), "device": str(dev),
                "threads": torch.get_num_threads(), "train_phases": len(train_set),
                "eval_phases": len(eval_set) if eval_set is not None else 0, "seed": tc.seed,
                "final_train_loss": history["epochs"][-1]["train_loss"] if history["epochs"] else None,
                "final_eval_loss": history["epochs"][-1].get("eval_loss") if history["epochs"] else None,
                "last_eval": last_eval, "torch": torch.__version__, "diffusers": diffusers.__version__,
                **({"distributed": dctx.to_dict()} if dctx is not None else {})}

    def checkpoint(epoch):
        if dctx is not None and not dctx.is_main:  # rank 0 writes; every rank waits until it has
            dd.barrier()
            return
        extra = {}
        if dev.type == "cuda":
            extra["rng.cuda"] = torch.cuda.get_rng_state()
        run_state = {"epoch": epoch, "step": step, "train_time_s": train_time, "history": history}
        if dctx is not None:
            run_state["distributed"] = dctx.to_dict()
        save_train_state(resume_path, model=model, ema=ema, optimizer=optimizer, lr_scheduler=lr_sched, generator=gen,
                         state=run_state)
        save_model(out_dir, ema.model, facts(epoch))
        atomic_write_json(out_dir / "history.json", history)
        _plot(history, out_dir)
        if dctx is not None:
            dd.barrier()

    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=total_steps, initial=step, desc=config.name, unit="step", dynamic_ncols=True)
        if log is print:
            log = tqdm.write
    status, epochs_this_call, epoch_times = "completed", 0, []
    epoch = epoch0
    try:
        for epoch in range(epoch0 + 1, tc.epochs + 1):
            t_ep = time.perf_counter()
            model.train()
            tot = 0.0
            cnt: float = 0  # samples (an int; the float sum over the processes when distributed)
            if dctx is None:
                batches, noise = batcher.epoch(gen), gen
            else:
                batches, noise = _rank_batches(batcher, dctx, tc.seed, epoch, per_rank), dd.noise_generator(
                    tc.seed, epoch, dctx.rank)
            for obs, t, act in batches:
                loss = model.loss(obs, t, act, noise) if dctx is None else ddp(obs, t, act, noise)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if tc.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
                optimizer.step()
                lr_sched.step()
                ema.update(model)
                step += 1
                lv = float(loss.detach())
                tot, cnt = tot + lv * len(t), cnt + len(t)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(epoch=epoch, loss=f"{lv:.4f}", lr=f"{lr_sched.get_last_lr()[0]:.2e}", refresh=False)
            if dctx is not None:  # the mean over every rank's samples
                tot, cnt = dd.sum_across(tot, cnt)
            rec = {"epoch": epoch, "step": step, "train_loss": tot / max(cnt, 1), "lr": lr_sched.get_last_lr()[0]}
            if ev is not None and (dctx is None or dctx.is_main):
                rec["eval_loss"] = _eval_loss(ema.model, ev[0], ev[1], ev[2], ev[3], tc.seed + 3, tc.batch_size)
            do_eval = ev is not None and (dctx is None or dctx.is_main) and (
                (tc.eval_every and epoch % tc.eval_every == 0) or epoch == tc.epochs)
            if do_eval:
                assert ev is not None and eval_set is not None  # do_eval needs the eval split
                t_e = time.perf_counter()
                r = evaluate_rollouts(ema.model, eval_set, steps=eval_steps(tc.eval_steps), n_phases=tc.eval_phases,
                                      seed=tc.seed + 4, rows_n=ev[0], batch_size=tc.batch_size)
                r.update(epoch=epoch, time_s=round(time.perf_counter() - t_e, 2))
                history["evals"].append(r)
            dt = time.perf_counter() - t_ep
            train_time += dt
            rec["epoch_time_s"] = round(dt, 3)
            history["epochs"].append(rec)
            epoch_times.append(dt)
            epochs_this_call += 1
            msg = f"epoch {epoch}/{tc.epochs}  loss {rec['train_loss']:.4f}"
            if "eval_loss" in rec:
                msg += f"  eval {rec['eval_loss']:.4f}"
            if do_eval:
                msg += f"  final {history['evals'][-1]['final_pos_cm_median']:.2f} cm / {history['evals'][-1]['final_ang_deg_median']:.2f} deg"
            log(msg + f"  ({dt:.1f} s)")
            out_of_time = tc.max_minutes and (time.perf_counter() - t_start) > 60.0 * tc.max_minutes
            if dctx is not None:  # rank 0's clock decides for all: every rank stops after the same epoch
                out_of_time = dd.broadcast_flag(bool(out_of_time))
            stop_now = stop_after_epochs is not None and epochs_this_call >= stop_after_epochs
            if epoch % tc.checkpoint_every == 0 or epoch == tc.epochs or out_of_time or stop_now:
                checkpoint(epoch)
            if out_of_time or stop_now:
                status = "time_limit" if out_of_time else "stopped"
                break
    finally:
        if bar is not None:
            bar.close()
    last = history["epochs"][-1] if history["epochs"] else {}
    return TrainResult(out_dir=out_dir, status=status, epochs_done=epoch if history["epochs"] else 0, steps=step,
                       resumed_from_epoch=resumed_from, wall_time_s=time.perf_counter() - t_start, train_time_s=train_time,
                       seconds_per_epoch=float(np.mean(epoch_times)) if epoch_times else float("nan"),
                       train_loss=last.get("train_loss", float("nan")), eval_loss=last.get("eval_loss"),
                       last_eval=history["evals"][-1] if history["evals"] else None, n_parameters=n_parameters(model.net))


def estimate_epoch_time(config: PolicyConfig, train_set: PhaseSet, *, device: str | torch.device = "cpu",
                        steps: int = 6) -> dict:
    """Time ``steps`` full training steps (batch, forward, backward, AdamW, EMA) after one warm-up step
    and extrapolate to an epoch and to the configured run. Nothing is written."""
    from .diffusion import DiffusionModel
    from .ema import EMA

    tc = config.train
    dev = _device(device)
    if tc.num_threads:
        torch.set_num_threads(tc.num_threads)
    torch.manual_seed(tc.seed)
    model = DiffusionModel(config, *fit_normalizers(train_set, config.space, config.rotation)).to(dev)
    ema = EMA(model, tc.ema_decay)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay)
    rows_n, act_n = _tensors(train_set, model, dev)
    batcher = PhaseBatcher(rows_n, act_n, tc.batch_size)
    gen = torch.Generator().manual_seed(0)
    it = batcher.epoch(gen)
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        obs, t, act = next(it)
        loss = model.loss(obs, t, act, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ema.update(model)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        if i:
            times.append(time.perf_counter() - t0)
    per_step = float(np.median(times))
    per_epoch = per_step * len(batcher)
    return {"model": config.name, "size": config.size, "n_parameters": int(sum(p.numel() for p in model.net.parameters())),
            "device": str(dev), "threads": torch.get_num_threads(), "batch_size": tc.batch_size,
            "steps_per_epoch": len(batcher), "seconds_per_step": round(per_step, 4),
            "seconds_per_epoch": round(per_epoch, 1), "epochs": tc.epochs,
            "estimated_run_minutes": round(per_epoch * tc.epochs / 60.0, 1),
            "epochs_in_60_minutes": int(3600 // per_epoch) if per_epoch > 0 else None}
