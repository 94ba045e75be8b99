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


def _compact_png(path: str, colors: int = 256) -> None:
    """Re-save a screenshot with an adaptive palette (about a third of the size; for the docs)."""
    from PIL import Image

    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=colors, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    small.save(path, optimize=True)


def main(argv: list[str] | None = None) -> int:
    """Regenerate the screenshots of docs/viz.md: the demo episode (mirrored ghost; rotated ghost as a
    Panda), a dataset episode and a run file when given, and the live viewer."""
    import numpy as np

    from .episode import demo_episode
    from .html import write_html
    from .live import serve
    from .scene import SceneOptions, build_scene

    p = argparse.ArgumentParser(prog="python -m hybrid_planner.viz.screenshot", description=main.__doc__)
    p.add_argument("--out", default="docs/img", help="folder for viz_*.png (default docs/img)")
    p.add_argument("--step", type=int, default=52, help="demo step to show (48-57 collide)")
    p.add_argument("--dataset-dir", default=None, help="folder of the dataset files (default: the shipped ones)")
    p.add_argument("--episode", type=int, default=0, help="dataset episode (default 0)")
    p.add_argument("--run", default=None, help="a run file to show (its first episode)")
    p.add_argument("--no-live", action="store_true", help="skip the live-viewer screenshot")
    args = p.parse_args(argv)
    out = Path(args.out)
    jobs = [("viz_demo", demo_episode(), SceneOptions(), args.step),
            ("viz_rotate180", demo_episode(ghost_placement="rotate_180"), SceneOptions(spheres="robot"), args.step)]
    try:
        from .sources import from_dataset

        v = from_dataset("collision_avoidance", args.episode, directory=args.dataset_dir)
        jobs.append(("viz_dataset", v, SceneOptions(), int(np.argmin(v.min_clearance))))
    except HybridPlannerError as exc:  # no dataset file on this machine
        print(f"skipping the dataset screenshot: {exc}")
    if args.run:
        from .sources import from_run

        v = from_run(args.run)
        jobs.append(("viz_run", v, SceneOptions(), int(np.argmin(v.min_clearance))))
    with tempfile.TemporaryDirectory(prefix="hp-viz-") as tmp:
        for name, view, opts, step in jobs:
            page = Path(tmp) / f"{name}.html"
            rep = write_html(view, page, opts)
            shot = screenshot(f"{page.resolve().as_uri()}#step={step}", out / f"{name}.png")
            _compact_png(shot.path)
            print(f"{out / (name + '.png')}: step {step}; page {rep.n_bytes / 1e6:.2f} MB built in {rep.seconds:.2f} s, "
                  f"rendered in {shot.seconds:.1f} s")
    if not args.no_live:
        with serve(build_scene(demo_episode())) as viewer:
            shot = screenshot(viewer.url, out / "viz_live.png", budget_ms=1500)
        _compact_png(shot.path)
        print(f"{out / 'viz_live.png'}: live viewer at {viewer.url}, rendered in {shot.seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
