"""Figures of the simulated evaluation (matplotlib, Agg), drawn from run files.

Each function takes loaded :class:`~hybrid_planner.evaluation.run.RunResult` s (or run-file paths)
and writes one PNG, returning its path:

* :func:`accuracy_maps` — thesis fig. 4.5: final position error at each target over the pick and
  place areas, target yaw (blue) and reached yaw (green) as ticks, training targets as white dots.
* :func:`smoothness_profiles` — fig. 4.6 / 4.8 / A.5–A.10: per-step max over the joints of
  |velocity|, |acceleration|, |jerk| of the *executed* joints in one phase, mean over episodes and
  the full range (or a central percentile band), replan steps marked, cuRobo's limits drawn.
* :func:`joint_smoothness` — fig. 4.7: one joint's signed velocity, acceleration and jerk with its
  datasheet and cuRobo limits.
* :func:`collision_heatmap` — fig. 4.9: colliding phases per configuration and phase, sphere model
  and exact meshes side by side.
* :func:`log_distance` — figs. A.1–A.4: log10 distance and angle of the end effector to the
  phase's target over the episode, mean and range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError, OptionalDependencyError
from ..limits import DATASHEET_LIMITS, DT, PLANNING_LIMITS

__all__ = ["accuracy_maps", "smoothness_profiles", "joint_smoothness", "collision_heatmap", "log_distance",
           "plt_module"]

PHASES = ("pick", "place", "retract")
_KINDS = (("vel", "velocity", "rad/s"), ("acc", "acceleration", "rad/s²"), ("jerk", "jerk", "rad/s³"))


def plt_module():
    """matplotlib.pyplot on the Agg backend (raises OptionalDependencyError naming the extra)."""
    try:
        import matplotlib
    except ImportError:  # pragma: no cover
        raise OptionalDependencyError("matplotlib", "plot") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _runs(runs):
    from .run import RunResult, load_run

    out = []
    for r in runs:
        out.append(r if isinstance(r, RunResult) else load_run(r))
    if not out:
        raise InputError("runs", "need at least one run")
    return out


def _label(run) -> str:
    return run.name


def _save(fig, path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return p


def _yaw(quat_wijk: np.ndarray) -> np.ndarray:
    """Yaw (rad) of the gripper's x axis projected on the table, from (..., 4) (w, i, j, k)."""
    from ..pose import quat_to_matrix

    R = quat_to_matrix(quat_wijk)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


# ============================================================================ fig 4.5
def accuracy_maps(runs, path, *, train_targets=None, vmax_cm: float | None = None) -> Path:
    """Final position error over the pick (left) and place (right) areas, one row per run.

    Args:
        runs: run results or run-file paths.
        path: PNG to write.
        train_targets: optional (N, 3, 7) training targets (white dots).
        vmax_cm: top of the colour scale (default: the largest error, at least 1 cm).
    """
    plt = plt_module()
    runs = _runs(runs)
    errs = [100.0 * r.arrays["pos_err_m"] for r in runs]
    vmax = vmax_cm or max(1.0, max(float(e[:, :2].max()) for e in errs))
    fig, axes = plt.subplots(len(runs), 2, figsize=(8.6, 3.3 * len(runs) + 0.6), squeeze=False,
                             constrained_layout=True)
    sc = None
    for i, (run, err) in enumerate(zip(runs, errs)):
        A = run.arrays
        for ph in range(2):
            ax = axes[i, ph]
            ax.set_facecolor("#2b2b3a")
            area = A["pick_area" if ph == 0 else "place_area"][0]
            if train_targets is not None:
                tt = np.asarray(train_targets)[:, ph]
                ax.scatter(tt[:, 0], tt[:, 1], s=3, c="white", alpha=0.35, linewidths=0, label="training targets")
            tg = A["targets"][:, ph]
            ee = A["ee_pose"][:, ph, -1]
            sc = ax.scatter(tg[:, 0], tg[:, 1], c=err[:, ph], cmap="inferno_r", vmin=0.0, vmax=vmax, s=42,
                            edgecolors="k", linewidths=0.4, zorder=3)
            L = 0.012
            for yaw, col, lab in ((_yaw(tg[:, 3:7]), "tab:blue", "target yaw"),
                                  (_yaw(ee[:, 3:7]), "tab:green", "reached yaw")):
                for k in range(len(tg)):
                    ax.plot([tg[k, 0] - L * np.cos(yaw[k]), tg[k, 0] + L * np.cos(yaw[k])],
                            [tg[k, 1] - L * np.sin(yaw[k]), tg[k, 1] + L * np.sin(yaw[k])], color=col, lw=1.2,
                            zorder=4, label=lab if k == 0 else None)
            pad = 0.02
            ax.set_xlim(area[0] - pad, area[1] + pad)
            ax.set_ylim(area[2] - pad, area[3] + pad)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
            if i == len(runs) - 1:
                ax.set_xlabel("x (m)", fontsize=8)
            mean = float(err[:, ph].mean())
            head = f"{PHASES[ph]} area\n" if i == 0 else ""
            ax.set_title(f"{head}mean {10 * mean:.1f} mm (n={len(tg)})", fontsize=8)
            if ph == 0:
                ax.set_ylabel(f"{_label(run)}\ny (m)", fontsize=8)
            if i == 0 and ph == 0:
                ax.legend(loc="upper left", fontsize=6, framealpha=0.8)
    fig.colorbar(sc, ax=axes, shrink=min(0.9, 3.0 / len(runs) + 0.3), label="final position error (cm)")
    fig.suptitle("Accuracy over the pick and place areas (thesis fig. 4.5)", fontsize=10)
    return _save(fig, path)


# ============================================================================ fig 4.6 / 4.8
def _profiles(run, phase: int, dt: float):
    from .metrics import max_abs_profiles

    Q = run.arrays["q"][:, phase]
    prof = [max_abs_profiles(q, dt) for q in Q]
    return {k: np.stack([p[k] for p in prof]) for k, _, _ in _KINDS}


def smoothness_profiles(runs, path, *, phase: int = 0, band: str = "range", title: str | None = None,
                        log: bool = True) -> Path:
    """Per-step max over the joints of |v|, |a|, |jerk| of the executed joints in ``phase``.

    Args:
        band: ``"range"`` (min to max over episodes, the thesis's 100 percentile) or ``"p75"``
            (the central 75 %, thesis A.6/A.8/A.10).
        log: logarithmic y axes (the expert's jerk and a raw model's spikes differ by orders).
    """
    plt = plt_module()
    runs = _runs(runs)
    if band not in ("range", "p75"):
        raise InputError("band", f"expected 'range' or 'p75', got {band!r}")
    dt = runs[0].config.dt
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 8.5), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for r_i, run in enumerate(runs):
        prof = _profiles(run, phase, run.config.dt)
        c = colors[r_i % len(colors)]
        for ax, (k, _, _) in zip(axes, _KINDS):
            P = prof[k]
            x = np.arange(1, P.shape[1] + 1)
            lo, hi = (P.min(0), P.max(0)) if band == "range" else np.percentile(P, [12.5, 87.5], axis=0)
            ax.fill_between(x, np.maximum(lo, 1e-6), np.maximum(hi, 1e-6), color=c, alpha=0.18, linewidth=0)
            ax.plot(x, np.maximum(P.mean(0), 1e-6), color=c, lw=1.6, label=_label(run))
    lims = {"vel": [(float(DATASHEET_LIMITS.v_max.min()), "velocity limit (joints 1–4)")],
            "acc": [(float(PLANNING_LIMITS.a_max.min()), "cuRobo acc. (joint 2: 7.5)"),
                    (float(PLANNING_LIMITS.a_max.max()), "cuRobo acc. 15")],
            "jerk": [(float(PLANNING_LIMITS.j_max.max()), "cuRobo jerk 500")]}
    steps = runs[0].arrays.get("plan_steps", np.array([0, 8, 16, 24, 32]))
    for ax, (k, name, unit) in zip(axes, _KINDS):
        for val, lab in lims[k]:
            ax.axhline(val, color="tab:red", ls="--", lw=1.0, label=lab)
        for s in steps[1:]:
            ax.axvline(int(s), color="0.6", ls=":", lw=0.8)
        if log:
            ax.set_yscale("log")
        ax.set_ylabel(f"max |{name}| ({unit})")
        ax.grid(alpha=0.3, which="both", lw=0.4)
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[2].legend(fontsize=7, loc="upper right", handles=[h for h in axes[2].get_legend_handles_labels()[0][-1:]])
    axes[-1].set_xlabel(f"step of the {PHASES[phase]} phase (dt = {dt:g} s); dotted: replans")
    band_txt = "full range over episodes" if band == "range" else "central 75 % of episodes"
    fig.suptitle(title or f"Smoothness of the executed joints, {PHASES[phase]} phase: mean line, {band_txt} shaded",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


# ============================================================================ fig 4.7
def joint_smoothness(run, path, *, joint: int = 3, phase: int = 0) -> Path:
    """Signed velocity, acceleration and jerk of joint ``joint`` (0-based; 3 = joint 4) in ``phase``:
    mean over episodes, full range shaded, datasheet (red) and cuRobo (orange) limits."""
    from .metrics import step_profiles

    plt = plt_module()
    run = _runs([run])[0]
    if not 0 <= joint < 7:
        raise InputError("joint", f"must be in [0, 6], got {joint}")
    Q = run.arrays["q"][:, phase]
    prof = [step_profiles(q, run.config.dt) for q in Q]
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 8.0), sharex=True)
    lims = {"vel": (DATASHEET_LIMITS.v_max, PLANNING_LIMITS.v_max), "acc": (DATASHEET_LIMITS.a_max, PLANNING_LIMITS.a_max),
            "jerk": (DATASHEET_LIMITS.j_max, PLANNING_LIMITS.j_max)}
    for ax, (k, name, unit) in zip(axes, _KINDS):
        P = np.stack([p[k][:, joint] for p in prof])
        x = np.arange(1, P.shape[1] + 1)
        ax.fill_between(x, P.min(0), P.max(0), alpha=0.25, color="tab:blue", linewidth=0, label="range")
        ax.plot(x, P.mean(0), color="tab:blue", lw=1.6, label="mean")
        ds, cu = lims[k]
        top = 1.15 * max(float(np.abs(P).max()), float(cu[joint]))
        for sgn in (1, -1):
            if ds[joint] <= top:
                ax.axhline(sgn * ds[joint], color="tab:red", lw=1.0, label="datasheet" if sgn > 0 else None)
            if cu[joint] < ds[joint]:
                ax.axhline(sgn * cu[joint], color="tab:orange", lw=1.0, ls="--", label="cuRobo" if sgn > 0 else None)
        if ds[joint] > top:
            ax.text(0.01, 0.95, f"datasheet ±{ds[joint]:g} {unit} off scale", transform=ax.transAxes, fontsize=7,
                    va="top", color="tab:red")
        ax.set_ylim(-top, top)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3, lw=0.4)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel(f"step of the {PHASES[phase]} phase")
    fig.suptitle(f"{_label(run)}: joint {joint + 1}, {PHASES[phase]} phase (thesis fig. 4.7)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


# ============================================================================ fig 4.9
def collision_heatmap(runs, path) -> Path:
    """Colliding phases per configuration (rows) and phase (columns), sphere model and exact meshes."""
    plt = plt_module()
    runs = _runs(runs)
    labels = [_label(r) for r in runs]
    S = np.array([r.arrays["sphere_collides"].sum(axis=0) for r in runs], dtype=float)
    M = np.array([r.arrays["mesh_collides"].sum(axis=0) if r.config.mesh_check else np.full(3, np.nan)
                  for r in runs], dtype=float)
    E = np.array([r.arrays["q"].shape[0] for r in runs])
    vmax = max(1.0, float(np.nanmax(np.concatenate([S, M]))) if np.isfinite(np.nanmax(np.concatenate([S, M])))
               else 1.0)
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 0.42 * len(runs) + 2.2), sharey=True)
    for ax, D, title in ((axes[0], S, "sphere model"), (axes[1], M, "exact meshes (coal)")):
        im = ax.imshow(np.nan_to_num(D, nan=0.0), cmap="Reds", vmin=0, vmax=vmax, aspect="auto")
        for i in range(D.shape[0]):
            for j in range(3):
                txt = "–" if np.isnan(D[i, j]) else f"{int(D[i, j])}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=8,
                        color="white" if (not np.isnan(D[i, j]) and D[i, j] > vmax / 2) else "black")
        ax.set_xticks(range(3), PHASES)
        ax.set_title(title, fontsize=9)
    axes[0].set_yticks(range(len(runs)), [f"{l} (n={e})" for l, e in zip(labels, E)], fontsize=8)
    fig.colorbar(im, ax=axes, shrink=0.8, label="colliding phases")
    fig.suptitle("Collisions during the simulated evaluation (at most one per phase; thesis fig. 4.9)", fontsize=10,
                 y=1.0 + 0.25 / (0.42 * len(runs) + 2.2))
    return _save(fig, path)


# ============================================================================ A.1-A.4
def log_distance(runs, path, *, band: bool = True) -> Path:
    """log10 of the end effector's distance (m) and angle (rad) to the current phase's target over
    the episode (3 x 34 steps); one row per run, mean line and range over episodes."""
    from ..pose import pose_error

    plt = plt_module()
    runs = _runs(runs)
    fig, axes = plt.subplots(len(runs), 2, figsize=(10.0, 2.6 * len(runs)), squeeze=False, sharex=True)
    for i, run in enumerate(runs):
        A = run.arrays
        ee, tg = A["ee_pose"], A["targets"]  # (E, 3, T, 7), (E, 3, 7)
        pos, ang = pose_error(ee, tg[:, :, None, :])
        T = ee.shape[2]
        pos, ang = pos.reshape(pos.shape[0], -1), ang.reshape(ang.shape[0], -1)
        x = np.arange(pos.shape[1])
        for ax, D, name in ((axes[i, 0], pos, "distance (m)"), (axes[i, 1], ang, "angle (rad)")):
            L = np.log10(np.maximum(D, 1e-6))
            if band:
                ax.fill_between(x, L.min(0), L.max(0), alpha=0.25, linewidth=0)
            ax.plot(x, L.mean(0), lw=1.4)
            for b in (T, 2 * T):
                ax.axvline(b, color="0.5", ls=":", lw=0.8)
            ax.set_ylabel(f"log10 {name}")
            ax.grid(alpha=0.3, lw=0.4)
            ax.set_title(f"{_label(run)}", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("episode step (pick | place | retract)")
    fig.suptitle("Log distance of the end effector to its target (thesis A.1–A.4): mean and range", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
