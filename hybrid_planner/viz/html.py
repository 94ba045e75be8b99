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
import tempfile
import time
from dataclasses import dataclass

from ..errors import OptionalDependencyError
from .colors import BACKGROUND
from .scene import Scene, SceneOptions, build_scene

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
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="hp-panel">
  <h1>{title}</h1>
  <div>{info}</div>
  <div id="hp-legend">{legend}</div>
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
      " s &middot; " + info.phase + "<br>" +
      (info.clearance === null ? "" : ("least clearance " + (100 * info.clearance).toFixed(1) + " cm &middot; ")) +
      (hit ? "<span class=hit>" + info.collisions + " colliding pairs</span>" : "no collision");
    document.body.dataset.step = s;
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


def page_html(scene: Scene) -> str:
    """The page of ``scene`` as one HTML string."""
    if not isinstance(scene, Scene):
        from ..errors import InputError

        raise InputError("scene", f"expected a Scene, got {type(scene).__name__}")
    lines = ",\n".join('"' + base64.b64encode(pack_command(c)).decode("ascii") + '"' for c in scene.commands)
    legend = "\n".join(f'<div class="row"><span class="sw" style="background:{c}"></span>{_html.escape(label)}</div>'
                       for label, c in scene.legend)
    info = " &middot; ".join(f"{_html.escape(str(k))}: {_html.escape(str(v))}" for k, v in scene.info.items())
    meta = {"n_steps": scene.n_steps, "dt": scene.dt, "fps": scene.fps, "steps": scene.steps}
    return _TEMPLATE.format(bg_top=BACKGROUND[0], bg_bottom=BACKGROUND[1], title=_html.escape(scene.title or "hybrid_planner episode"), info=info, legend=legend,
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


def write_html(view_or_scene, path: str | os.PathLike, options: SceneOptions | None = None, *, robot=None) -> HtmlReport:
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
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".viz-", suffix=".html", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    data = text.encode("utf-8")
    return HtmlReport(path, len(data), len(meshcat_js().encode("utf-8")), time.perf_counter() - t0, scene)
