"""Draw docs/img/architecture.png: the data flow of docs/architecture.md, with matplotlib only.

Run: ``.venv/bin/python docs/img/make_architecture.py`` (writes ``docs/img/architecture.png``; ``--out``
for another path). matplotlib lays nothing out by itself, so this script does: every box is sized
from its rendered text (DejaVu Sans / Sans Mono, shipped with matplotlib, so the sizes are the same
on every machine), boxes sit in a column grid, and :func:`check_layout` refuses to write a picture
whose boxes overlap or leave the canvas. graphviz would lay it out alone but is not a dependency
(``dot`` is not installed here), and the mermaid diagram in the page does not render offline.

The boxes are the data :data:`BOXES` (no matplotlib needed to read them):
``tests/test_docs_architecture.py`` checks that every ``hybrid_planner/...`` path and dotted name
in them exists, like those of the page. Units of every coordinate below: inches.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Box", "BOXES", "ARROWS", "Layout", "layout", "check_layout", "draw", "main"]


@dataclass(frozen=True)
class Box:
    """One box: ``key``, a bold ``title``, ``lines`` of text (a leading ``"`"`` sets a line in monospace,
    which is how module paths and names appear), its grid ``col`` and its centre height ``y`` (in)."""

    key: str
    title: str
    lines: tuple[str, ...]
    col: int
    y: float
    kind: str = "stage"  # stage (the loop), side (offline / viewer)


BOXES: tuple[Box, ...] = (
    Box("data", "Data and training (offline)",
        ("`hybrid_planner/datasets/", "`load_dataset → Dataset", "`hybrid_planner/policies/train.py",
         "`train → hybrid_planner/checkpoints/"), col=0, y=8.55, kind="side"),
    Box("observation", "1  Observation",
        ("`hybrid_planner/observation.py", "`Observation", "joints (t+1, 7) rad, target (7,),",
         "other arm's spheres (t+1, 61, 4) m", "`make_history → (34, 509)"),
        col=0, y=5.65),
    Box("proposal", "2  Proposal",
        ("`hybrid_planner/planner.py", "`LinearInterpolationPolicy.sample", "or `hybrid_planner/policies/policy.py",
         "`DiffusionPolicy.sample", "→ (n, 34, 7) rad"), col=1, y=6.95),
    Box("forecast", "3  Forecast",
        ("`hybrid_planner/forecast.py", "`make_forecast → Forecast", "(t+1, 61, 4) → (34, N, 4) m",
         "`hybrid_planner/motion_library.py"), col=1, y=4.35),
    Box("refinement", "4  Refinement",
        ("`hybrid_planner/refine.py", "`refine → RefineResult", "`hybrid_planner/refinement/scp.py",
         "`Refiner.refine", "SCP: OSQP QPs, sphere clearances", "q (34, 7) rad"), col=2, y=5.65),
    Box("certificate", "5  Certificate",
        ("`hybrid_planner/refinement/certificate.py", "`certify_trajectory → Certificate",
         "public: `hybrid_planner.refine.certify", "`hybrid_planner/reachability.py"), col=3, y=5.65),
    Box("viewer", "Viewer",
        ("`hybrid_planner/viz/", "`show_plan, from_run, write_html"), col=1, y=1.55, kind="side"),
    Box("metrics", "7  Metrics",
        ("`hybrid_planner/evaluation/metrics.py", "`episode_metrics → EpisodeMetrics", "`summarize → table row",
         "`hybrid_planner/evaluation/run.py"), col=2, y=1.55),
    Box("executor", "6  Executor",
        ("`hybrid_planner/evaluation/executor.py", "`Executor.run_episode → EpisodeRecord",
         "`hybrid_planner/evaluation/sim.py", "`PandaSim (PyBullet)"), col=3, y=1.55),
)

#: (from, to, label, from side, to side); sides: l, r, t, b.
ARROWS: tuple[tuple[str, str, str, str, str], ...] = (
    ("data", "proposal", "checkpoint", "r", "l"),
    ("observation", "proposal", "history", "r", "l"),
    ("observation", "forecast", "seen spheres", "r", "l"),
    ("proposal", "refinement", "", "r", "l"),
    ("forecast", "refinement", "obstacles", "r", "l"),
    ("refinement", "certificate", "", "r", "l"),
    ("certificate", "executor", "PlanResult: q, status, certificate", "b", "t"),
    ("executor", "metrics", "records", "l", "r"),
    ("metrics", "viewer", "run files", "l", "r"),
)

#: The group box around the stages :meth:`hybrid_planner.planner.Planner.plan` runs.
GROUP = ("proposal", "forecast", "refinement", "certificate")
GROUP_LABEL = ("hybrid_planner/planner.py  Planner.plan(obs) → PlanResult   "
               "(90 ms deadline; a verified stop when nothing is safe)")

TITLE_PT, TEXT_PT, LABEL_PT = 11.5, 9.0, 8.5
PAD_X, PAD_Y, LINE_GAP = 0.16, 0.12, 1.28  # in, in, line height / font size
COL_GAP, MARGIN = 0.75, 0.35
COLORS = {"stage": ("#eef4fb", "#2f5d8a"), "side": ("#f4f4f4", "#777777"), "group": "#c0504d"}


@dataclass(frozen=True)
class Layout:
    """Where everything goes: ``rects[key] = (x0, y0, width, height)`` in inches, the canvas size."""

    rects: dict[str, tuple[float, float, float, float]]
    group: tuple[float, float, float, float]
    width: float
    height: float


def _text_size(fig, text: str, size: float, *, mono: bool = False, bold: bool = False) -> tuple[float, float]:
    """(width, height) in inches of ``text`` as rendered."""
    t = fig.text(0, 0, text, fontsize=size, family="DejaVu Sans Mono" if mono else "DejaVu Sans",
                 weight="bold" if bold else "normal")
    bb = t.get_window_extent(fig.canvas.get_renderer())
    t.remove()
    return bb.width / fig.dpi, bb.height / fig.dpi


def _line(text: str) -> tuple[str, bool]:
    """(text, monospace?) of one box line: a leading backtick switches to monospace after it
    (``"or `hybrid_planner/x.py"`` keeps ``"or "`` in the sans font)."""
    head, sep, tail = text.partition("`")
    return (tail, True) if sep and not head else (text, False)


def _box_size(fig, box: Box) -> tuple[float, float]:
    w, _ = _text_size(fig, box.title, TITLE_PT, bold=True)
    for ln in box.lines:
        head, sep, tail = ln.partition("`")
        if sep and head:  # mixed line: sans prefix + mono rest
            w = max(w, _text_size(fig, head, TEXT_PT)[0] + _text_size(fig, tail, TEXT_PT, mono=True)[0])
        else:
            text, mono = _line(ln)
            w = max(w, _text_size(fig, text, TEXT_PT, mono=mono)[0])
    h = (TITLE_PT + TEXT_PT * len(box.lines)) * LINE_GAP / 72.0
    return w + 2 * PAD_X, h + 2 * PAD_Y


def layout(fig) -> Layout:
    """Size every box from its text and place the columns left to right."""
    sizes = {b.key: _box_size(fig, b) for b in BOXES}
    n_cols = max(b.col for b in BOXES) + 1
    col_w = [max(sizes[b.key][0] for b in BOXES if b.col == c) for c in range(n_cols)]
    x0 = [MARGIN + 0.25 + sum(col_w[:c]) + COL_GAP * c for c in range(n_cols)]
    rects = {}
    for b in BOXES:
        w, h = sizes[b.key]
        cx = x0[b.col] + col_w[b.col] / 2
        rects[b.key] = (cx - w / 2, b.y - h / 2, w, h)
    g = [rects[k] for k in GROUP]
    gx0 = min(r[0] for r in g) - 0.22
    gx1 = max(r[0] + r[2] for r in g) + 0.22
    gy0 = min(r[1] for r in g) - 0.22
    gy1 = max(r[1] + r[3] for r in g) + 0.5
    width = x0[-1] + col_w[-1] + MARGIN + 0.45  # room on the right for the loop arrow
    height = max(max(r[1] + r[3] for r in rects.values()), gy1) + MARGIN
    return Layout(rects, (gx0, gy0, gx1 - gx0, gy1 - gy0), width, height)


def _overlap(a, b, gap: float = 0.0) -> bool:
    return (a[0] < b[0] + b[2] + gap and b[0] < a[0] + a[2] + gap
            and a[1] < b[1] + b[3] + gap and b[1] < a[1] + a[3] + gap)


def check_layout(lay: Layout, min_gap: float = 0.25) -> None:
    """Raise ValueError when two boxes come closer than ``min_gap`` in, a box leaves the canvas, or a
    box outside the group touches the group's frame (its label included)."""
    keys = list(lay.rects)
    for i, a in enumerate(keys):
        ra = lay.rects[a]
        if ra[0] < 0.1 or ra[1] < 0.45 or ra[0] + ra[2] > lay.width - 0.1 or ra[1] + ra[3] > lay.height - 0.1:
            raise ValueError(f"box {a!r} leaves the canvas: {ra}")
        if a not in GROUP and _overlap(ra, lay.group, 0.05):
            raise ValueError(f"box {a!r} overlaps the Planner.plan group {lay.group}")
        for b in keys[i + 1:]:
            if _overlap(ra, lay.rects[b], min_gap):
                raise ValueError(f"boxes {a!r} and {b!r} are closer than {min_gap} in")


def _anchor(rect, side: str) -> tuple[float, float]:
    x, y, w, h = rect
    return {"l": (x, y + h / 2), "r": (x + w, y + h / 2), "t": (x + w / 2, y + h), "b": (x + w / 2, y)}[side]


def draw(out: Path, dpi: int = 150) -> Path:
    """Render the picture to ``out`` (PNG) and return the path; raises ValueError for a bad layout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    fig = plt.figure(figsize=(10, 10), dpi=dpi)
    lay = layout(fig)
    check_layout(lay)
    fig.set_size_inches(lay.width, lay.height)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, lay.width)
    ax.set_ylim(0, lay.height)
    ax.set_axis_off()

    gx, gy, gw, gh = lay.group
    ax.add_patch(FancyBboxPatch((gx, gy), gw, gh, boxstyle="round,pad=0,rounding_size=0.12", fill=False,
                                ec=COLORS["group"], lw=1.4, ls=(0, (5, 3))))
    # right-aligned: the checkpoint arrow crosses the frame's top left
    ax.text(gx + gw - 0.15, gy + gh - 0.2, GROUP_LABEL, fontsize=LABEL_PT + 0.5, color=COLORS["group"], va="center",
            ha="right", family="DejaVu Sans Mono")

    for b in BOXES:
        x, y, w, h = lay.rects[b.key]
        face, edge = COLORS[b.kind]
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0,rounding_size=0.08", fc=face, ec=edge,
                                    lw=1.2, ls="-" if b.kind == "stage" else (0, (3, 2))))
        ty = y + h - PAD_Y - TITLE_PT * LINE_GAP / 72.0 / 2
        ax.text(x + PAD_X, ty, b.title, fontsize=TITLE_PT, weight="bold", va="center", family="DejaVu Sans",
                color=edge)
        ty -= (TITLE_PT + TEXT_PT) * LINE_GAP / 72.0 / 2
        for ln in b.lines:
            head, sep, tail = ln.partition("`")
            if sep and head:
                t = ax.text(x + PAD_X, ty, head, fontsize=TEXT_PT, va="center", family="DejaVu Sans")
                hw = t.get_window_extent(fig.canvas.get_renderer()).width / fig.dpi
                ax.text(x + PAD_X + hw, ty, tail, fontsize=TEXT_PT, va="center", family="DejaVu Sans Mono",
                        color="#1a1a1a")
            else:
                text, mono = _line(ln)
                ax.text(x + PAD_X, ty, text, fontsize=TEXT_PT, va="center",
                        family="DejaVu Sans Mono" if mono else "DejaVu Sans", color="#1a1a1a" if mono else "#333333")
            ty -= TEXT_PT * LINE_GAP / 72.0

    style = dict(arrowstyle="-|>", mutation_scale=13, lw=1.3, color="#444444", shrinkA=2, shrinkB=2)
    for a, b, label, sa, sb in ARROWS:
        p, q = _anchor(lay.rects[a], sa), _anchor(lay.rects[b], sb)
        ax.add_patch(FancyArrowPatch(p, q, **style))
        if label:
            vertical = abs(q[0] - p[0]) < 1e-6
            f = 0.62 if vertical else 0.5  # vertical labels below the group's frame
            mx, my = p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])
            ax.text(mx + (0.1 if vertical else 0), my + (0 if vertical else 0.12), label, fontsize=LABEL_PT,
                    ha="left" if vertical else "center", va="center" if vertical else "bottom", color="#444444",
                    bbox=dict(fc="white", ec="none", pad=1.0))

    # the closed loop: the executor re-observes every 8 steps and plans again
    ex = lay.rects["executor"]
    ob = lay.rects["observation"]
    lane_x, lane_y = lay.width - MARGIN - 0.1, 0.22
    start = (ex[0] + ex[2], ex[1] + ex[3] / 2)
    pts = [start, (lane_x, start[1]), (lane_x, lane_y), (ob[0] + ob[2] / 2, lane_y)]
    ax.plot([p[0] for p in pts], [p[1] for p in pts], color="#2f5d8a", lw=1.3)
    ax.add_patch(FancyArrowPatch(pts[-1], (ob[0] + ob[2] / 2, ob[1]), **{**style, "color": "#2f5d8a"}))
    ax.text((pts[2][0] + pts[3][0]) / 2, lane_y + 0.1, "closed loop: execute 8 steps in PyBullet, re-observe, "
            "plan again (5 plans per 34-step phase)", fontsize=LABEL_PT, ha="center", va="bottom", color="#2f5d8a",
            bbox=dict(fc="white", ec="none", pad=1.0))

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "architecture.png")
    ap.add_argument("--dpi", type=int, default=150)
    args = ap.parse_args(argv)
    print(draw(args.out, args.dpi))


if __name__ == "__main__":
    main()
