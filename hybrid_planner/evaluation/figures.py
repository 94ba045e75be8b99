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

from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError, OptionalDependencyError
from ..robot.limits import DATASHEET_LIMITS, PLANNING_LIMITS

if TYPE_CHECKING:
    import os

    from .run import RunResult

__all__ = ["accuracy_maps", "smoothness_profiles", "joint_smoothness", "collision_heatmap", "log_distance",
           "plt_module"]

PHASES = ("pick", "place", "retract")
_KINDS = (("vel", "velocity", "rad/s"), ("acc", "acceleration", "rad/s²"), ("jerk", "jerk", "rad/s³"))


def plt_module() -> ModuleType:
    """matplotlib.pyplot on the Agg backend (raises OptionalDependencyError naming the extra)."""
    try:
        import matplotlib
    except ImportError:  # pragma: no cover
        raise OptionalDependencyError("matplotlib", "plot") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _runs(runs: Sequence[RunResult | str | os.PathLike]) -> list[RunResult]:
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
    from ..robot.pose import quat_to_matrix

    R = quat_to_matrix(quat_wijk)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


# ============================================================================ fig 4.5
def accuracy_maps(runs: Sequence[RunResult | str | os.PathLike], path: str | os.PathLike, *,
                  train_targets: np.ndarray | None = None, vmax_cm: float | None = None) -> Path:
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


# Line styles of the runs in one smoothness figure: two runs with the same data (a blending ablation
# whose default equals "never") must both stay visible, so each run differs from the others in line
# style and marker as well as colour, the first runs are drawn wider and below the later ones (an
# identical later line leaves the earlier one showing as an outline), and the markers are staggered.
_LINESTYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_LEGEND_OUTSIDE = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)


def _run_style(i: int, n: int, colors: list[str]) -> dict:
    """Line2D keywords of run ``i`` of ``n`` in a smoothness figure (unique (linestyle, marker) pair
    for up to 8 runs; width 2.8 (first) down to 1.3 (last) points, later runs on top)."""
    period = max(n, 4)
    return dict(color=colors[i % len(colors)], ls=_LINESTYLES[i % len(_LINESTYLES)],
                marker=_MARKERS[i % len(_MARKERS)], markevery=(i % period, period), ms=4.5,
                lw=2.8 - 1.5 * i / max(n - 1, 1), zorder=3 + i)


def _smoothness_limits() -> dict[str, list[tuple[float, str]]]:
    """cuRobo's / the datasheet's limit lines per kind: [(value, legend label)]."""
    return {"vel": [(float(DATASHEET_LIMITS.v_max.min()), "velocity limit (joints 1–4)")],
            "acc": [(float(PLANNING_LIMITS.a_max.min()), "cuRobo acc. (joint 2: 7.5)"),
                    (float(PLANNING_LIMITS.a_max.max()), "cuRobo acc. 15")],
            "jerk": [(float(PLANNING_LIMITS.j_max.max()), "cuRobo jerk 500")]}


def _log_floor(means: list[np.ndarray], lows: list[np.ndarray]) -> float:
    """Bottom of a log axis: half the smallest positive value of the mean lines and the bands' lower
    edges, but no lower than an eighth of the smallest positive mean (a band whose lower edge is an arm
    at rest, 0, or nearly so, then runs off the bottom instead of stretching the axis to 1e-6)."""
    m_pos = [float(m[m > 0].min()) for m in means if np.any(m > 0)]
    if not m_pos:
        return 1e-6
    m_min = min(m_pos)
    l_pos = [float(v[v > 0].min()) for v in lows if np.any(v > 0)]
    return 0.5 * max(min([m_min] + l_pos), m_min / 4.0)


def _smoothness_figure(runs, *, phase: int, band: str, title: str | None, log: bool):
    """The figure of :func:`smoothness_profiles` (not saved): 3 axes (|v|, |a|, |jerk|); run lines
    carry ``gid="run"``, limit lines ``gid="limit"``; every legend sits outside its axes (right)."""
    plt = plt_module()
    runs = _runs(runs)
    if band not in ("range", "p75"):
        raise InputError("band", f"expected 'range' or 'p75', got {band!r}")
    if phase not in (0, 1, 2):
        raise InputError("phase", f"must be 0 (pick), 1 (place) or 2 (retract), got {phase!r}")
    dt = runs[0].config.dt
    fig, axes = plt.subplots(3, 1, figsize=(11.0, 8.5), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    means: dict[str, list[np.ndarray]] = {k: [] for k, _, _ in _KINDS}
    lows: dict[str, list[np.ndarray]] = {k: [] for k, _, _ in _KINDS}
    for r_i, run in enumerate(runs):
        prof = _profiles(run, phase, run.config.dt)
        style = _run_style(r_i, len(runs), colors)
        for ax, (k, _, _) in zip(axes, _KINDS):
            P = prof[k]
            x = np.arange(1, P.shape[1] + 1)
            lo, hi = (P.min(0), P.max(0)) if band == "range" else np.percentile(P, [12.5, 87.5], axis=0)
            ax.fill_between(x, np.maximum(lo, 1e-6), np.maximum(hi, 1e-6), color=style["color"], alpha=0.15,
                            linewidth=0, zorder=1)
            means[k].append(P.mean(0))
            lows[k].append(np.asarray(lo))
            ax.plot(x, np.maximum(P.mean(0), 1e-6), label=_label(run), gid="run", **style)
    lims = _smoothness_limits()
    steps = runs[0].arrays.get("plan_steps", np.array([0, 8, 16, 24, 32]))
    for ax, (k, name, unit) in zip(axes, _KINDS):
        for (val, lab), ls in zip(lims[k], ("--", (0, (6, 2, 1, 2)))):
            ax.axhline(val, color="tab:red", ls=ls, lw=1.2, label=lab, gid="limit", zorder=2)
        for s in steps[1:]:
            ax.axvline(int(s), color="0.6", ls=":", lw=0.8, zorder=0)
        if log:
            ax.set_yscale("log")
            ax.set_ylim(bottom=_log_floor(means[k], lows[k]))
        ax.set_ylabel(f"max |{name}| ({unit})")
        ax.grid(alpha=0.3, which="both", lw=0.4)
        # the runs once (top), each axis's limits beside it
        handles = [h for h in ax.get_lines() if h.get_gid() == "limit" or (ax is axes[0] and h.get_gid() == "run")]
        ax.legend(handles=handles, **_LEGEND_OUTSIDE)
    axes[-1].set_xlabel(f"step of the {PHASES[phase]} phase (dt = {dt:g} s); dotted: replans")
    band_txt = "full range over episodes" if band == "range" else "central 75 % of episodes"
    fig.suptitle(title or f"Smoothness of the executed joints, {PHASES[phase]} phase: mean line, {band_txt} shaded",
                 fontsize=10)
    fig.tight_layout()
    return fig


def smoothness_profiles(runs: Sequence[RunResult | str | os.PathLike], path: str | os.PathLike, *, phase: int = 0,
                        band: str = "range", title: str | None = None, log: bool = True) -> Path:
    """Per-step max over the joints of |v| (rad/s), |a| (rad/s²), |jerk| (rad/s³) of the executed
    joints in ``phase``: one line (mean over episodes) and shaded band per run, replans dotted,
    cuRobo's / the datasheet's limits dashed red; legends outside the axes, right.

    Args:
        runs: run results or run-file paths; up to 8 get a unique (line style, marker) pair.
        path: PNG to write.
        phase: 0 pick, 1 place, 2 retract.
        band: ``"range"`` (min to max over episodes, the thesis's 100 percentile) or ``"p75"``
            (the central 75 %, thesis A.6/A.8/A.10).
        title: the figure's title (default: phase and band).
        log: logarithmic y axes (the expert's jerk and a raw model's spikes differ by orders); a band
            that reaches the bottom of the axis goes down to 0 (an arm at rest).
    """
    return _save(_smoothness_figure(runs, phase=phase, band=band, title=title, log=log), path)


# ============================================================================ fig 4.7
def _joint_figure(run, *, joint: int, phase: int):
    """The figure of :func:`joint_smoothness` (not saved); limit lines carry ``gid="limit"``, the
    legends sit outside the axes (right)."""
    from .metrics import step_profiles

    plt = plt_module()
    run = _runs([run])[0]
    if not 0 <= joint < 7:
        raise InputError("joint", f"must be in [0, 6], got {joint}")
    if phase not in (0, 1, 2):
        raise InputError("phase", f"must be 0 (pick), 1 (place) or 2 (retract), got {phase!r}")
    Q = run.arrays["q"][:, phase]
    prof = [step_profiles(q, run.config.dt) for q in Q]
    fig, axes = plt.subplots(3, 1, figsize=(10.5, 8.0), sharex=True)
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
                ax.axhline(sgn * ds[joint], color="tab:red", lw=1.0, label="datasheet" if sgn > 0 else None,
                           gid="limit")
            if cu[joint] < ds[joint]:
                ax.axhline(sgn * cu[joint], color="tab:orange", lw=1.0, ls="--", label="cuRobo" if sgn > 0 else None,
                           gid="limit")
        if ds[joint] > top:  # a legend entry without a line, so no text lies on a limit line
            ax.plot([], [], color="none", label=f"datasheet ±{ds[joint]:g} {unit}:\noff scale")
        ax.set_ylim(-top, top)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3, lw=0.4)
        ax.legend(**_LEGEND_OUTSIDE)
    axes[-1].set_xlabel(f"step of the {PHASES[phase]} phase")
    fig.suptitle(f"{_label(run)}: joint {joint + 1}, {PHASES[phase]} phase (thesis fig. 4.7)", fontsize=10)
    fig.tight_layout()
    return fig


def joint_smoothness(run: RunResult | str | os.PathLike, path: str | os.PathLike, *, joint: int = 3,
                     phase: int = 0) -> Path:
    """Signed velocity (rad/s), acceleration (rad/s²) and jerk (rad/s³) of joint ``joint`` (0-based;
    3 = joint 4) in ``phase`` (0 pick, 1 place, 2 retract): mean over episodes, full range shaded,
    datasheet (red) and cuRobo (orange) limits; legends outside the axes, right."""
    return _save(_joint_figure(run, joint=joint, phase=phase), path)


# ============================================================================ fig 4.9
def _count_scale(plt, vmax: int):
    """Discrete colour map and norm for integer counts 0..``vmax``: one colour per count (bins
    centred on the integers), and the colour bar's ticks (every count up to 10, else integer steps)."""
    from matplotlib.colors import BoundaryNorm
    from matplotlib.ticker import MaxNLocator

    n = vmax + 1
    cmap = plt.get_cmap("Reds", n).with_extremes(bad="0.88")
    norm = BoundaryNorm(np.arange(-0.5, vmax + 1.0, 1.0), n)
    ticks = np.arange(n) if n <= 11 else MaxNLocator(integer=True)
    return cmap, norm, ticks


def _collision_figure(runs):
    """The figure of :func:`collision_heatmap` (not saved); returns (figure, colour bar)."""
    plt = plt_module()
    runs = _runs(runs)
    labels = [_label(r) for r in runs]
    S = np.array([r.arrays["sphere_collides"].sum(axis=0) for r in runs], dtype=float)
    M = np.array([r.arrays["mesh_collides"].sum(axis=0) if r.config.mesh_check else np.full(3, np.nan)
                  for r in runs], dtype=float)
    E = np.array([r.arrays["q"].shape[0] for r in runs])
    both = np.concatenate([S, M])
    vmax = max(1, int(np.nanmax(both))) if np.isfinite(both).any() else 1
    cmap, norm, ticks = _count_scale(plt, vmax)
    height = 0.42 * len(runs) + 2.2
    fig, axes = plt.subplots(1, 2, figsize=(9.0, height), sharey=True, constrained_layout=True)
    for ax, D, title in ((axes[0], S, "sphere model"), (axes[1], M, "exact meshes (coal)")):
        im = ax.imshow(np.ma.masked_invalid(D), cmap=cmap, norm=norm, aspect="auto")
        for i in range(D.shape[0]):
            for j in range(3):
                txt = "–" if np.isnan(D[i, j]) else f"{int(D[i, j])}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=8,
                        color="white" if (not np.isnan(D[i, j]) and D[i, j] > vmax / 2) else "black")
        ax.set_xticks(range(3), PHASES)
        ax.set_title(title, fontsize=9)
    axes[0].set_yticks(range(len(runs)), [f"{l} (n={e})" for l, e in zip(labels, E)], fontsize=8)
    cbar = fig.colorbar(im, ax=axes, shrink=min(0.8, 4.0 / height), ticks=ticks, label="colliding phases")
    cbar.minorticks_off()
    fig.suptitle("Collisions during the simulated evaluation (at most one per phase; thesis fig. 4.9)", fontsize=10)
    return fig, cbar


def collision_heatmap(runs: Sequence[RunResult | str | os.PathLike], path: str | os.PathLike) -> Path:
    """Colliding phases per configuration (rows) and phase (columns), sphere model and exact meshes
    side by side: one colour per count (integers 0..max), "–" where the meshes were not checked."""
    fig, _ = _collision_figure(runs)
    return _save(fig, path)


# ============================================================================ A.1-A.4
def log_distance(runs: Sequence[RunResult | str | os.PathLike], path: str | os.PathLike, *, band: bool = True) -> Path:
    """log10 of the end effector's distance (m) and angle (rad) to the current phase's target over
    the episode (3 x 34 steps); one row per run, mean line and range over episodes."""
    from ..robot.pose import pose_error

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
