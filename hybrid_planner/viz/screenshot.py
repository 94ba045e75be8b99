"""Screenshots of viewer pages in headless Chromium (WebGL through SwiftShader, no GPU needed).

Used by ``tests/test_viz_browser.py`` and to make the pictures in ``docs/viz.md``::

    python -m hybrid_planner.viz.screenshot --out docs/img

Chromium is Debian's ``chromium`` package (``scripts/system_deps.sh`` installs it); it runs with a
fresh profile, no network features, and a virtual-time budget so the page has rendered when
the picture is taken.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import HybridPlannerError

__all__ = ["find_chromium", "screenshot", "ScreenshotError", "main"]

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class ScreenshotError(HybridPlannerError):
    """Chromium is missing or did not write the screenshot."""


def find_chromium() -> str | None:
    """Path of a Chromium executable (``$CHROMIUM`` first), or None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in _CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass(frozen=True)
class Shot:
    path: str
    seconds: float


def screenshot(url: str, out_png: str | os.PathLike, *, size: tuple[int, int] = (1280, 800), budget_ms: int = 8000,
               timeout_s: float = 120.0, chromium: str | None = None) -> Shot:
    """Render ``url`` (``file://...`` or ``http://127.0.0.1:...``) to a PNG.

    Args:
        url: the page (a local path is turned into a ``file://`` URL).
        out_png: where to write the picture.
        size: window (width, height) px.
        budget_ms: virtual time the page gets before the picture is taken.
        timeout_s: wall-clock limit.
        chromium: the executable (default :func:`find_chromium`).
    """
    exe = chromium or find_chromium()
    if exe is None:
        raise ScreenshotError("no Chromium found (install Debian's chromium package: scripts/system_deps.sh)")
    if "://" not in url:
        url = Path(url).resolve().as_uri()
    out = Path(out_png).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        out.unlink()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hp-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-extensions", "--disable-dev-shm-usage", "--hide-scrollbars", "--mute-audio",
               f"--user-data-dir={profile}", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
               "--ignore-gpu-blocklist", f"--window-size={int(size[0])},{int(size[1])}",
               f"--virtual-time-budget={int(budget_ms)}", f"--screenshot={out}", url]
        try:
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout_s,
                                  stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise ScreenshotError(f"Chromium did not finish within {timeout_s:g} s") from None
    if not out.is_file() or out.stat().st_size == 0:
        tail = proc.stderr.decode("utf-8", "replace")[-800:]
        raise ScreenshotError(f"Chromium (exit {proc.returncode}) wrote no screenshot; stderr tail:\n{tail}")
    return Shot(str(out), time.perf_counter() - t0)


def main(argv=None) -> int:
    """Regenerate the screenshots of docs/viz.md (the demo episode; a dataset episode if present)."""
    from .episode import demo_episode
    from .html import write_html
    from .scene import SceneOptions

    p = argparse.ArgumentParser(prog="python -m hybrid_planner.viz.screenshot", description=main.__doc__)
    p.add_argument("--out", default="docs/img", help="folder for viz_*.png")
    p.add_argument("--step", type=int, default=52, help="episode step to show (demo: 48-57 collide)")
    args = p.parse_args(argv)
    out = Path(args.out)
    with tempfile.TemporaryDirectory(prefix="hp-viz-") as tmp:
        jobs = [("viz_demo", demo_episode(), SceneOptions()),
                ("viz_rotate180", demo_episode(ghost_placement="rotate_180"), SceneOptions(spheres="robot"))]
        try:
            from .sources import from_dataset

            jobs.append(("viz_dataset", from_dataset("collision_avoidance", 0), SceneOptions()))
        except Exception as exc:  # no dataset file on this machine
            print(f"skipping the dataset screenshot: {exc}")
        for name, view, opts in jobs:
            page = Path(tmp) / f"{name}.html"
            rep = write_html(view, page, opts)
            step = args.step if name != "viz_dataset" else int(max(range(view.n_steps), key=lambda t: len(view.collisions[t])))
            shot = screenshot(f"{page.resolve().as_uri()}#step={step}", out / f"{name}.png")
            print(f"{out / (name + '.png')}: page {rep.n_bytes / 1e6:.2f} MB built in {rep.seconds:.2f} s, "
                  f"rendered in {shot.seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
