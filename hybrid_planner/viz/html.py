"""A self-contained, animated HTML page of a :class:`~hybrid_planner.viz.scene.Scene`.

The page inlines the Meshcat viewer (``main.min.js`` from the ``meshcat`` pip package, about
0.85 MB) and the scene's commands as base64 msgpack, decoded synchronously in order — no
network, no server, no CDN: it opens offline from ``file://``. Beside the 3-D view it shows a
legend, the step, phase, colliding pairs and least clearance, and takes keys:
space (play / pause), left / right (one step), home (first step).

A URL fragment ``#step=N`` opens the page paused at step ``N``; ``panel=0`` hides the legend
panel and ``controls=0`` Meshcat's controls (e.g. ``page.html#step=52&panel=0``, for screenshots).
"""

from __future__ import annotations

import base64
import html as _html
import json
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .._atomic import atomic_open
from ..errors import OptionalDependencyError
from .colors import BACKGROUND
from .scene import Scene, SceneOptions, build_scene

if TYPE_CHECKING:
    from ..robot.model import RobotModel
    from .episode import EpisodeView

__all__ = ["meshcat_js", "pack_command", "page_html", "write_html", "HtmlReport"]


def _require_meshcat():
    try:
        import meshcat  # noqa: F401
        import umsgpack  # noqa: F401
    except ImportError:
        raise OptionalDependencyError("meshcat", "viz") from None


def meshcat_js() -> str:
    """The Meshcat viewer's JavaScript bundle (``meshcat/viewer/dist/main.min.js``)."""
    _require_meshcat()
    import meshcat

    path = os.path.join(os.path.dirname(meshcat.__file__), "viewer", "dist", "main.min.js")
    with open(path, encoding="utf-8") as f:
        return f.read()


def pack_command(cmd: dict) -> bytes:
    """msgpack bytes of a lowered command (what the viewer's ``handle_command_bytearray`` takes)."""
    _require_meshcat()
    import umsgpack

    return umsgpack.packb(cmd)


_TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
  body {{ margin: 0; overflow: hidden; font: 13px/1.35 system-ui, sans-serif;
    background: linear-gradient({bg_top}, {bg_bottom}); }}
  #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
  #hp-panel {{ position: absolute; left: 10px; top: 10px; padding: 8px 10px; color: #eee;
    background: rgba(10, 12, 16, 0.72); border-radius: 6px; max-width: 330px; pointer-events: none; }}
  #hp-panel h1 {{ font-size: 14px; margin: 0 0 4px 0; }}
  #hp-panel .sw {{ display: inline-block; width: 12px; height: 12px; border-radius: 2px; margin-right: 6px;
    vertical-align: -1px; }}
  #hp-panel .row {{ white-space: nowrap; }}
  #hp-status {{ margin-top: 6px; font-variant-numeric: tabular-nums; }}
  #hp-status .hit {{ color: #ff5050; font-weight: bold; }}
  #hp-keys {{ margin-top: 4px; color: #aaa; font-size: 11px; }}
  #hp-notes {{ margin-top: 6px; }}
  #hp-notes div {{ margin-top: 2px; }}
  #hp-chart {{ margin-top: 6px; }}
  #hp-chart svg {{ display: block; }}
  #hp-chart .hp-caption {{ color: #aaa; font-size: 11px; }}
  body.hp-wide #hp-panel {{ max-width: 460px; }}
</style>
</head>
<body class="{body_class}">
<div id="meshcat-pane"></div>
<div id="hp-panel">
  <h1>{title}</h1>
  <div>{info}</div>
  <div id="hp-legend">{legend}</div>
  <div id="hp-notes">{notes}</div>
  <div id="hp-chart">{chart}</div>
  <div id="hp-status"></div>
  <div id="hp-keys">space: play/pause &middot; &larr; &rarr;: step &middot; home: first step</div>
</div>
<script>
{meshcat_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var HP_COMMANDS = [
{commands}
];
function hpDecode(b64) {{
  var s = atob(b64), n = s.length, out = new Uint8Array(n);
  for (var i = 0; i < n; i++) out[i] = s.charCodeAt(i);
  return out;
}}
var HP_ERRORS = [];
// the page's CSS gradient shows through the (transparent) WebGL canvas
viewer.set_property(["Background"], "visible", false);
for (var i = 0; i < HP_COMMANDS.length; i++) {{
  try {{ viewer.handle_command_bytearray(hpDecode(HP_COMMANDS[i])); }}
  catch (e) {{ HP_ERRORS.push(String(e)); console.error("command", i, e); }}
}}
HP_COMMANDS = null;
var HP = {meta};
(function () {{
  var anim = viewer.animator, status = document.getElementById("hp-status");
  var frame = 1.0 / HP.fps;
  function step() {{ return Math.max(0, Math.min(HP.n_steps - 1, Math.round(anim.time / frame))); }}
  function seek(s) {{ anim.pause(); anim.seek(s * frame); anim.display_progress(s * frame); show(); }}
  function show() {{
    var s = step(), info = HP.steps[s] || {{}};
    var hit = info.collisions > 0;
    status.innerHTML = "step " + s + " / " + (HP.n_steps - 1) + " &middot; t = " + (s * HP.dt).toFixed(2) +
      " s &middot; " + (info.note || info.phase) + "<br>" +
      (info.clearance === null ? "" : ("least clearance " + (100 * info.clearance).toFixed(1) + " cm &middot; ")) +
      (hit ? "<span class=hit>" + info.collisions + " colliding pairs</span>" : "no collision");
    document.body.dataset.step = s;
    var cur = document.getElementById("hp-cursor");
    if (cur && HP.n_steps > 1) {{
      var x = (HP.chart_x0 + s * HP.chart_dx).toFixed(1);
      cur.setAttribute("x1", x); cur.setAttribute("x2", x);
    }}
  }}
  setInterval(show, 100);
  show();
  window.hpSeek = seek;
  document.addEventListener("keydown", function (ev) {{
    if (ev.key === " ") {{ if (anim.playing) anim.pause(); else anim.play(); ev.preventDefault(); }}
    else if (ev.key === "ArrowRight") seek(Math.min(HP.n_steps - 1, step() + 1));
    else if (ev.key === "ArrowLeft") seek(Math.max(0, step() - 1));
    else if (ev.key === "Home") seek(0);
  }});
  var m = /step=(\\d+)/.exec(window.location.hash);
  if (m) seek(Math.min(HP.n_steps - 1, parseInt(m[1], 10)));
  if (/panel=0/.test(window.location.hash)) document.getElementById("hp-panel").style.display = "none";
  if (/controls=0/.test(window.location.hash)) viewer.gui.domElement.style.display = "none";
  document.body.dataset.ready = HP_ERRORS.length ? "errors" : "ok";
}})();
</script>
</body>
</html>
"""


_CHART_W, _CHART_H, _CHART_PAD = 420, 96, 26


def clearance_chart(scene: Scene) -> tuple[str, dict]:
    """An inline SVG of ``scene.curves`` (clearance per step, cm) with the zero line, the margin and a
    cursor at the current step; ``("", {})`` when there are no curves. Returns the SVG and the
    cursor's geometry for the page's script."""
    from .colors import COLORS, hex_color

    curves = {k: v for k, v in scene.curves.items() if any(x is not None for x in v)}
    if not curves or scene.n_steps < 1:
        return "", {}
    vals = [100 * x for v in curves.values() for x in v if x is not None]
    lo = max(min(min(vals), -1.0), -20.0)
    hi = min(max(max(vals), 100 * (scene.margin_m or 0) + 1.0, 5.0), 40.0)
    x0, W, H = _CHART_PAD, _CHART_W - _CHART_PAD - 4, _CHART_H - 16
    dx = W / max(scene.n_steps - 1, 1)

    def y(cm):
        cm = min(max(cm, lo), hi)
        return 4 + (hi - cm) / (hi - lo) * (H - 8)

    parts = [f'<svg width="{_CHART_W}" height="{_CHART_H}" viewBox="0 0 {_CHART_W} {_CHART_H}" '
             f'xmlns="http://www.w3.org/2000/svg" font-size="9" fill="#ccc">',
             f'<rect x="{x0}" y="4" width="{W:.1f}" height="{H - 8}" fill="rgba(255,255,255,0.04)"/>',
             f'<line x1="{x0}" x2="{x0 + W:.1f}" y1="{y(0):.1f}" y2="{y(0):.1f}" stroke="#ff5050" stroke-width="1"/>',
             f'<text x="{x0 - 3}" y="{y(0) + 3:.1f}" text-anchor="end">0</text>',
             f'<text x="{x0 - 3}" y="{y(hi) + 6:.1f}" text-anchor="end">{hi:.0f}</text>',
             f'<text x="{x0 - 3}" y="{y(lo):.1f}" text-anchor="end">{lo:.0f}</text>']
    if scene.window is not None:
        a, b = scene.window
        parts.append(f'<rect data-window="{a}-{b}" x="{x0 + a * dx:.1f}" y="4" width="{max((b - a) * dx, 1.0):.1f}" '
                     f'height="{H - 8}" fill="rgba(46,204,64,0.16)"/>')
    if scene.margin_m:
        ym = y(100 * scene.margin_m)
        parts.append(f'<line x1="{x0}" x2="{x0 + W:.1f}" y1="{ym:.1f}" y2="{ym:.1f}" stroke="#ddd" '
                     f'stroke-dasharray="3,3" stroke-width="1"/>')
    for kind, v in curves.items():
        pts: list = []
        runs: list = []
        for t, x in enumerate(v):
            if x is None:
                if pts:
                    runs.append(pts)
                pts = []
            else:
                pts.append(f"{x0 + t * dx:.1f},{y(100 * x):.1f}")
        if pts:
            runs.append(pts)
        color = hex_color(COLORS.get(kind, 0xFFFFFF))
        for r in runs:
            parts.append(f'<polyline data-kind="{_html.escape(kind)}" points="{" ".join(r)}" fill="none" '
                         f'stroke="{color}" stroke-width="1.6"/>')
    parts.append(f'<line id="hp-cursor" x1="{x0}" x2="{x0}" y1="4" y2="{H - 4}" stroke="#fff" stroke-width="1"/>')
    parts.append(f'<text x="{x0}" y="{_CHART_H - 3}">step 0</text>')
    parts.append(f'<text x="{x0 + W:.1f}" y="{_CHART_H - 3}" text-anchor="end">step {scene.n_steps - 1}</text>')
    parts.append("</svg>")
    names = {"proposal": "proposal", "refined": "plan"}
    caption = ("least clearance to the other arm per step, cm ("
               + ", ".join(f'<span style="color:{hex_color(COLORS.get(k, 0xFFFFFF))}">{names.get(k, k)}</span>'
                           for k in curves)
               + ("; dashed: the margin" if scene.margin_m else "")
               + ("; shaded: the certified steps" if scene.window is not None else "") + ")")
    parts.append(f'<div class="hp-caption">{caption}</div>')
    return "".join(parts), {"chart_x0": x0, "chart_dx": dx}


def page_html(scene: Scene) -> str:
    """The page of ``scene`` as one HTML string."""
    if not isinstance(scene, Scene):
        from ..errors import InputError

        raise InputError("scene", f"expected a Scene, got {type(scene).__name__}")
    lines = ",\n".join('"' + base64.b64encode(pack_command(c)).decode("ascii") + '"' for c in scene.commands)
    legend = "\n".join(f'<div class="row"><span class="sw" style="background:{c}"></span>{_html.escape(label)}</div>'
                       for label, c in scene.legend)
    info = " &middot; ".join(f"{_html.escape(str(k))}: {_html.escape(str(v))}" for k, v in scene.info.items())
    notes = "\n".join(f"<div>{_html.escape(line)}</div>" for line in scene.notes)
    chart, geom = clearance_chart(scene)
    meta = {"n_steps": scene.n_steps, "dt": scene.dt, "fps": scene.fps, "steps": scene.steps, **geom}
    return _TEMPLATE.format(bg_top=BACKGROUND[0], bg_bottom=BACKGROUND[1], title=_html.escape(scene.title or "hybrid_planner episode"), info=info, legend=legend,
                            notes=notes, chart=chart, body_class="hp-wide" if (notes or chart) else "",
                            meshcat_js=meshcat_js(), commands=lines,
                            meta=json.dumps(meta, separators=(",", ":")).replace("</", "<\\/"))


@dataclass(frozen=True)
class HtmlReport:
    """What :func:`write_html` wrote.

    Attributes:
        path: the page.
        n_bytes: its size; viewer_bytes: of which the inlined Meshcat viewer.
        seconds: time to build and write it.
        scene: the scene it shows.
    """

    path: str
    n_bytes: int
    viewer_bytes: int
    seconds: float
    scene: Scene


def write_html(view_or_scene: EpisodeView | Scene, path: str | os.PathLike, options: SceneOptions | None = None, *,
               robot: RobotModel | None = None) -> HtmlReport:
    """Write a self-contained animated page of an episode (or an already built scene), atomically.

    Args:
        view_or_scene: an :class:`~hybrid_planner.viz.episode.EpisodeView` or a :class:`Scene`.
        path: the ``.html`` file to write (folders are created).
        options: what to draw (when given a view).
        robot: robot model (default the Panda).
    """
    t0 = time.perf_counter()
    _require_meshcat()
    scene = view_or_scene if isinstance(view_or_scene, Scene) else build_scene(view_or_scene, options, robot=robot)
    text = page_html(scene)
    path = os.fspath(path)
    data = text.encode("utf-8")
    with atomic_open(path, "wb") as f:  # mode 644, like every file the package writes
        f.write(data)
    return HtmlReport(path, len(data), len(meshcat_js().encode("utf-8")), time.perf_counter() - t0, scene)
