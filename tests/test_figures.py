"""Evaluation figures (hybrid_planner.evaluation.figures): what a reader must be able to see.

Issue #17 item 2: every legend entry's line stays visible (also when two runs coincide), the
collision colour bar shows integer counts only, and no legend covers a limit line.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from hybrid_planner.errors import InputError  # noqa: E402
from hybrid_planner.evaluation import EvalConfig  # noqa: E402
from hybrid_planner.evaluation import figures  # noqa: E402
from hybrid_planner.evaluation.run import RunResult  # noqa: E402
from hybrid_planner.robot.limits import STEPS_PER_PHASE  # noqa: E402
from hybrid_planner.robot import HOME_Q  # noqa: E402

T = STEPS_PER_PHASE


def _q(n_episodes: int, amplitude: float, seed: int, rest_episode: bool = False) -> np.ndarray:
    """(E, 3, T, 7) joint paths: HOME_Q plus a smooth swing per episode (rad); with
    ``rest_episode`` the last episode holds still (zero velocity, acceleration, jerk)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, T)[:, None]
    q = np.empty((n_episodes, 3, T, 7))
    for e in range(n_episodes):
        for p in range(3):
            w = rng.uniform(0.5, 1.5, 7)
            q[e, p] = HOME_Q + amplitude * w * (1.0 - np.cos(np.pi * s)) / 2.0
    if rest_episode:
        q[-1] = HOME_Q
    return q


def _run(name: str, q: np.ndarray, sphere=None, mesh=None, mesh_check: bool = True) -> RunResult:
    E = q.shape[0]
    A = {"episode_ids": np.arange(E), "q": q, "plan_steps": np.arange(0, T, 8)[:5],
         "sphere_collides": np.zeros((E, 3), bool) if sphere is None else np.asarray(sphere, bool),
         "mesh_collides": np.zeros((E, 3), bool) if mesh is None else np.asarray(mesh, bool)}
    return RunResult(name=name, model="linear", refine=False, forecast=None, config=EvalConfig(mesh_check=mesh_check),
                     summary={}, episodes=[], arrays=A)


@pytest.fixture()
def blending_trio():
    """The blending ablation's shape: 'default' has the same data as 'never' (no non-smooth switch)."""
    q_all, q_never = _q(4, 0.8, seed=1), _q(4, 0.8, seed=2)
    return [_run("m+blendall", q_all), _run("m", q_never.copy()), _run("m+noblend", q_never.copy())]


def _close(fig):
    import matplotlib.pyplot as plt

    plt.close(fig)


# ---------------------------------------------------------------------------- blending: every line visible
def test_coinciding_runs_stay_distinguishable(blending_trio):
    fig = figures._smoothness_figure(blending_trio, phase=0, band="range", title=None, log=True)
    try:
        for ax in fig.axes:
            lines = [ln for ln in ax.get_lines() if ln.get_gid() == "run"]
            assert len(lines) == 3
            # colour aside (colour-blind readers, grey print), line style and marker differ
            shapes = [(str(ln.get_linestyle()), ln.get_marker()) for ln in lines]
            assert len(set(shapes)) == 3, shapes
            # 'm' and 'm+noblend' coincide: the one below is wider, so it shows around the one on top
            below, above = lines[1], lines[2]
            np.testing.assert_array_equal(below.get_ydata(), above.get_ydata())
            assert below.get_zorder() < above.get_zorder()
            assert below.get_linewidth() > above.get_linewidth()
            # their markers sit at different steps
            assert below.get_markevery() != above.get_markevery()
        legend = fig.axes[0].get_legend()
        runs = [h for h, t in zip(legend.legend_handles, legend.get_texts()) if t.get_text().startswith("m")]
        assert len(runs) == 3
        keys = [(h.get_color(), str(h.get_linestyle()), h.get_marker()) for h in runs]
        assert len(set(keys)) == 3 and len({k[1:] for k in keys}) == 3, keys
    finally:
        _close(fig)


def test_run_style_unique_for_eight_runs():
    colors = ["C0"] * 8  # the same colour: the pair (line style, marker) alone must tell them apart
    styles = [figures._run_style(i, 8, colors) for i in range(8)]
    assert len({(s["ls"], s["marker"]) for s in styles}) == 8
    widths = [s["lw"] for s in styles]
    assert widths == sorted(widths, reverse=True) and widths[-1] >= 1.0


# ---------------------------------------------------------------------------- smoothness: legends off the limit lines
def _limit_lines(fig):
    return [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == "limit"]


def _assert_legends_clear_limits(fig):
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    limits = _limit_lines(fig)
    assert legends and limits
    for leg in legends:
        lb = leg.get_window_extent(renderer)
        for ln in limits:
            assert not lb.overlaps(ln.get_window_extent(renderer)), (leg.get_texts()[0].get_text(), ln.get_label())


@pytest.mark.parametrize("band", ["range", "p75"])
def test_smoothness_legends_leave_limit_lines_visible(blending_trio, band):
    # jerk near cuRobo's 500 rad/s³ puts the limit line at the top of the axis, where legends used to sit
    fast = _run("fast", _q(3, 2.4, seed=3))
    fig = figures._smoothness_figure(blending_trio + [fast], phase=1, band=band, title=None, log=True)
    try:
        _assert_legends_clear_limits(fig)
        # every limit has a legend entry (the acceleration limits had none)
        labels = {t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()}
        assert {ln.get_label() for ln in _limit_lines(fig)} <= labels
    finally:
        _close(fig)


def test_joint_legends_leave_limit_lines_visible(blending_trio):
    fig = figures._joint_figure(blending_trio[0], joint=3, phase=0)
    try:
        _assert_legends_clear_limits(fig)
        # the off-scale note is a legend entry, not text on the plot
        assert not any(ax.texts for ax in fig.axes)
    finally:
        _close(fig)


def test_log_axis_not_stretched_by_an_arm_at_rest():
    run = _run("rest", _q(3, 0.8, seed=4, rest_episode=True))
    fig = figures._smoothness_figure([run], phase=0, band="range", title=None, log=True)
    try:
        for ax in fig.axes:
            mean = next(ln for ln in ax.get_lines() if ln.get_gid() == "run").get_ydata()
            assert ax.get_ylim()[0] >= mean.min() / 8.0 - 1e-12
    finally:
        _close(fig)


# ---------------------------------------------------------------------------- collisions: integer colour bar
@pytest.mark.parametrize("counts", [0, 1, 2, 3, 7])
def test_collision_colourbar_has_integer_ticks(counts):
    E = max(counts, 1)
    sphere = np.zeros((E, 3), bool)
    sphere[:counts, 1] = True
    runs = [_run("a", _q(E, 0.5, seed=5), sphere=sphere), _run("b", _q(E, 0.5, seed=6), mesh_check=False)]
    fig, cbar = figures._collision_figure(runs)
    try:
        fig.canvas.draw()
        ticks = np.asarray(cbar.get_ticks(), float)
        vmax = max(counts, 1)
        np.testing.assert_array_equal(ticks, np.arange(vmax + 1))
        assert cbar.ax.yaxis.get_minorticklocs().size == 0
        # one colour per count, none shared
        colours = {tuple(np.round(cbar.cmap(cbar.norm(k)), 6)) for k in range(vmax + 1)}
        assert len(colours) == vmax + 1
    finally:
        _close(fig)


def test_count_scale_many_counts_integer_ticks():
    plt = figures.plt_module()
    cmap, norm, ticks = figures._count_scale(plt, 101)
    assert cmap.N == 102 and norm(0) != norm(1) and norm(100) != norm(101)
    locs = np.asarray(ticks.tick_values(0, 101), float)
    assert locs.size >= 3 and np.all(locs == np.round(locs))


def test_collision_heatmap_writes_png(tmp_path):
    sphere = np.array([[True, False, False], [True, True, False]])
    p = figures.collision_heatmap([_run("a", _q(2, 0.5, seed=7), sphere=sphere)], tmp_path / "c.png")
    assert p.stat().st_size > 5_000


# ---------------------------------------------------------------------------- typed errors
def test_bad_arguments_name_the_field(blending_trio, tmp_path):
    with pytest.raises(InputError) as e:
        figures.smoothness_profiles(blending_trio, tmp_path / "s.png", band="p90")
    assert e.value.field == "band"
    with pytest.raises(InputError) as e:
        figures.smoothness_profiles(blending_trio, tmp_path / "s.png", phase=3)
    assert e.value.field == "phase"
    with pytest.raises(InputError) as e:
        figures.joint_smoothness(blending_trio[0], tmp_path / "j.png", joint=7)
    assert e.value.field == "joint"
    with pytest.raises(InputError) as e:
        figures.collision_heatmap([], tmp_path / "c.png")
    assert e.value.field == "runs"
