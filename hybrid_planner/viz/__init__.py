"""Meshcat views of episodes and evaluation runs: live on 127.0.0.1, or one self-contained page.

.. code-block:: python

    from hybrid_planner.viz import demo_episode, write_html, serve
    write_html(demo_episode(), "demo.html")        # animated, opens offline
    viewer = serve(demo_episode(), port=7000)      # live Meshcat server on 127.0.0.1:7000
    print(viewer.url); viewer.close()
    show_plan(obs, Planner().plan(obs), html="plan.html")   # one plan() call: proposal, plan, forecast, verdict

The pieces: :class:`EpisodeView` (an episode as plain arrays), :func:`build_scene` (the Meshcat
commands), :func:`write_html` (the page), :func:`serve` (the live viewer), and the adapters
:func:`from_dataset` / :func:`from_run`, and :func:`show_plan` (:func:`plan_scene`, :func:`plan_view`) for one
``plan()`` call. Colours are in :data:`COLORS` (docs/viz.md). Meshcat
is optional (``pip install 'hybrid-planner[viz]'``); without it the functions that need it raise
:class:`~hybrid_planner.errors.OptionalDependencyError`.
"""

from __future__ import annotations

from .._lazy import lazy_exports

__all__ = [
    "COLORS", "PATH_KINDS",
    "EpisodeView", "PathSegment", "Collision", "ee_points", "plan_segments", "demo_episode",
    "SceneOptions", "Scene", "build_scene",
    "write_html", "page_html", "HtmlReport",
    "serve", "LiveViewer", "PortInUseError",
    "from_dataset", "from_run",
    "show_plan", "plan_view", "plan_scene",
]

_WHERE = {
    "COLORS": "colors", "PATH_KINDS": "colors",
    "EpisodeView": "episode", "PathSegment": "episode", "Collision": "episode", "ee_points": "episode",
    "plan_segments": "episode", "demo_episode": "episode",
    "SceneOptions": "scene", "Scene": "scene", "build_scene": "scene",
    "write_html": "html", "page_html": "html", "HtmlReport": "html",
    "serve": "live", "LiveViewer": "live", "PortInUseError": "live",
    "from_dataset": "sources", "from_run": "sources",
    "show_plan": "plan", "plan_view": "plan", "plan_scene": "plan",
}


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__, globals())
