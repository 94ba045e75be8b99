"""The viewer in a real browser: headless Chromium (WebGL via SwiftShader) renders the offline page
and the live viewer; the pictures must show the scene, not a blank canvas.

Skipped only when no Chromium is installed (``scripts/setup.sh`` installs Debian's ``chromium`` through
``scripts/system_deps.sh`` when run as root; the skip reason says what to run otherwise).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("meshcat")
Image = pytest.importorskip("PIL.Image")

from hybrid_planner.viz import build_scene, demo_episode  # noqa: E402
from hybrid_planner.viz.colors import BACKGROUND  # noqa: E402
from hybrid_planner.viz.html import write_html  # noqa: E402
from hybrid_planner.viz.screenshot import find_chromium, screenshot  # noqa: E402

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason="no Chromium (headless, for the page tests): run 'sudo bash scripts/system_deps.sh' "
                                       "(scripts/setup.sh runs it when root) or set CHROMIUM=/path/to/chromium")

SIZE = (1280, 800)


def _rgb(png) -> np.ndarray:
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def _hex(c: str) -> np.ndarray:
    return np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)])


def _css_background(h: int, w: int) -> np.ndarray:
    """The page's CSS gradient, top to bottom, as the browser paints it (to within rounding)."""
    top, bottom = _hex(BACKGROUND[0]), _hex(BACKGROUND[1])
    s = (np.arange(h) + 0.5)[:, None] / h
    return np.broadcast_to((top + (bottom - top) * s)[:, None, :], (h, w, 3))


def _masks(img: np.ndarray) -> dict[str, float]:
    """Fractions of pixels: unlike the background, robot white, ghost purple, collision red."""
    diff = np.abs(img - _css_background(*img.shape[:2])).sum(axis=2)
    lo, hi = img.min(axis=2), img.max(axis=2)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return {
        "not_background": float((diff > 45).mean()),
        "robot_white": float(((lo > 170) & (hi - lo < 30)).mean()),
        "ghost_purple": float(((r > 110) & (b > 150) & (g < r - 25) & (g < b - 45)).mean()),
        "collision_red": float(((r > 170) & (g < 90) & (b < 90)).mean()),
    }


@pytest.fixture(scope="module")
def demo_scene():
    return build_scene(demo_episode())


def test_offline_page_renders_the_scene(demo_scene, tmp_path):
    page = tmp_path / "demo.html"
    write_html(demo_scene, page)
    shot = screenshot(f"{page.resolve().as_uri()}#step=52&panel=0&controls=0", tmp_path / "demo.png", size=SIZE)
    img = _rgb(shot.path)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    m = _masks(img)
    # step 52: the white Panda, the purple ghost spheres and red colliding pairs are on screen
    # (measured: 13 % unlike the background, 1.4 % robot white, 5 % purple, 1 % red)
    assert m["not_background"] > 0.08, m
    assert m["robot_white"] > 0.006, m
    assert m["ghost_purple"] > 0.02, m
    assert m["collision_red"] > 0.003, m


def test_the_detectors_can_fail(demo_scene, tmp_path):
    """Control: the same page without the robot's meshes and the collision highlights at a
    collision-free step shows no robot white and no red — so the checks above are not vacuous."""
    from dataclasses import replace

    keep = [c for c in demo_scene.commands
            if not (c["type"] == "set_object" and c["path"].startswith(("/meshcat/robot/", "/meshcat/collisions/")))]
    page = tmp_path / "no_robot.html"
    write_html(replace(demo_scene, commands=keep), page)
    img = _rgb(screenshot(f"{page.resolve().as_uri()}#step=5&panel=0&controls=0", tmp_path / "no_robot.png",
                          size=SIZE).path)
    m = _masks(img)
    assert m["robot_white"] < 0.001, m
    assert m["collision_red"] < 0.0005, m
    assert m["ghost_purple"] > 0.01, m  # the ghost is still drawn: WebGL did render


def test_live_viewer_renders_in_the_browser(demo_scene, tmp_path):
    from hybrid_planner.viz.live import serve

    with serve(demo_scene) as viewer:
        shot = screenshot(viewer.url, tmp_path / "live.png", size=SIZE, budget_ms=1500)
    img = _rgb(shot.path)
    lo, hi = img.min(axis=2), img.max(axis=2)
    assert float(((lo > 170) & (hi - lo < 30)).mean()) > 0.005  # the white Panda on Meshcat's blue sky
