"""``hybrid-planner viz``: show a dataset episode or an evaluation run in Meshcat.

Examples::

    hybrid-planner viz --episode 3                              # live viewer, collision-avoidance episode 3
    hybrid-planner viz --dataset ghost --episode 0 --html ep0.html
    hybrid-planner viz --run runs/eval/joint-unet.json --episode 412 --phase place --html run.html
    hybrid-planner viz --demo --html demo.html                  # a synthetic episode, no data needed

The live viewer runs a Meshcat server on 127.0.0.1 only and serves until Ctrl-C; ``--html``
writes one self-contained animated page that opens offline.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_arguments", "run"]

_PHASES = ("all", "pick", "place", "retract")
_GHOST = ("auto", "spheres", "meshes")
_SPHERES = ("auto", "none", "ghost", "robot", "both")
_MESHES = ("visual", "collision")
_KINDS = ("ground_truth", "proposal", "refined", "executed")


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1..65535, got {v}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hybrid-planner viz`` (no heavy imports here)."""
    src = parser.add_argument_group("what to show (one of)")
    g = src.add_mutually_exclusive_group()
    g.add_argument("--dataset", choices=("collision_avoidance", "ghost"), default=None,
                   help="a dataset episode (default when --run and --demo are absent: collision_avoidance)")
    g.add_argument("--run", metavar="PATH", default=None, help="an evaluation run file (.json written by the evaluation)")
    g.add_argument("--demo", action="store_true", help="a synthetic episode (needs no data)")
    src.add_argument("--episode", type=int, default=None,
                     help="dataset episode index / the run's episode id (default: 0 / the run's first)")
    src.add_argument("--phase", choices=_PHASES, default="all", help="one phase only (default: all)")
    src.add_argument("--dataset-dir", metavar="DIR", default=None, help="folder of the dataset files (default: shipped)")
    out = parser.add_argument_group("where")
    out.add_argument("--html", metavar="PATH", default=None, help="write a self-contained animated page instead of serving")
    out.add_argument("--port", type=_port, default=None, help="web port of the live viewer on 127.0.0.1 (default: first free from 7000)")
    out.add_argument("--zmq-port", type=_port, default=None, help="ZeroMQ port of the live viewer (default: first free from 6000)")
    out.add_argument("--open", action="store_true", help="open the live viewer in the default browser")
    look = parser.add_argument_group("what to draw")
    look.add_argument("--ghost", choices=_GHOST, default="auto",
                      help="ghost as spheres or as a second Panda (meshes need rotate_180); default auto")
    look.add_argument("--spheres", choices=_SPHERES, default="auto",
                      help="sphere sets to draw (default: the ghost's when it is drawn as spheres)")
    look.add_argument("--meshes", choices=_MESHES, default="visual", help="the actuated Panda's meshes (default visual)")
    look.add_argument("--paths", nargs="+", choices=_KINDS, default=None, metavar="KIND",
                      help=f"end-effector paths to draw ({', '.join(_KINDS)}; default: all the episode has)")
    look.add_argument("--no-collisions", action="store_true", help="do not highlight colliding sphere pairs")
    look.add_argument("--margin", type=float, default=0.0, help="collision margin in m (default 0: spheres intersect)")
    look.add_argument("--speed", type=float, default=1.0, help="playback speed (1 = real time)")


def _view(args):
    from dataclasses import replace

    from ..errors import InputError
    from .episode import demo_episode
    from .sources import from_dataset, from_run

    phase = None if args.phase == "all" else args.phase
    if args.demo:
        if phase is not None:
            raise InputError("phase", "--phase is not supported with --demo (it shows the whole synthetic episode)")
        view = demo_episode()
    elif args.run is not None:
        view = from_run(args.run, args.episode, phase=phase)
    else:
        view = from_dataset(args.dataset or "collision_avoidance", 0 if args.episode is None else args.episode,
                            phase=phase, directory=args.dataset_dir)
    if args.margin:
        view = replace(view, collision_margin=args.margin)
    return view


def run(args: argparse.Namespace) -> int:
    from .scene import SceneOptions, build_scene

    view = _view(args)
    opts = SceneOptions(ghost=args.ghost, spheres=args.spheres, robot_meshes=args.meshes,
                        paths=None if args.paths is None else tuple(args.paths),
                        collisions=not args.no_collisions, speed=args.speed)
    scene = build_scene(view, opts)
    hits = scene.stats["colliding_steps"]
    summary = (f"{scene.title}: {scene.n_steps} steps, ghost as {scene.ghost_mode}, "
               f"{hits} step{'s' if hits != 1 else ''} with colliding sphere pairs")
    if args.html:
        from .html import write_html

        rep = write_html(scene, args.html)
        print(f"{summary}\nwrote {rep.path} ({rep.n_bytes / 1e6:.1f} MB, of which the Meshcat viewer "
              f"{rep.viewer_bytes / 1e6:.1f} MB) in {rep.seconds:.1f} s")
        return 0
    from .live import serve

    viewer = serve(scene, port=args.port, zmq_port=args.zmq_port, open_browser=args.open)
    try:
        print(f"{summary}\nMeshcat viewer: {viewer.url}  (Open Controls -> Animations to play/scrub; Ctrl-C to stop)",
              flush=True)
        try:
            viewer.wait()
        except KeyboardInterrupt:  # the way to stop a live viewer: not an error
            print("stopped", flush=True)
            return 0
        print("hybrid-planner viz: the Meshcat server stopped unexpectedly", file=sys.stderr)
        return 1
    finally:
        viewer.close()
