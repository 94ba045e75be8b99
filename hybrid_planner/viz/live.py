"""The live viewer: a Meshcat server on 127.0.0.1 and the episode sent to it.

:func:`serve` starts the server (a child process, :mod:`hybrid_planner.viz._server`), sends the
scene of an episode, and returns a :class:`LiveViewer` whose ``url`` a browser on the same
machine opens (``http://127.0.0.1:PORT/static/``). Both the web and the ZeroMQ socket are
bound to the loopback address only. The episode is animated with Meshcat's own controls
(Open Controls -> Animations: play, pause, time scrubber).

A port that is taken raises :class:`PortInUseError` (an :class:`~hybrid_planner.errors.InputError`
naming the port); without a port the server takes the first free one from 7000 (web) and
6000 (ZeroMQ), as Meshcat does.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

from .._validate import check_range
from ..errors import HybridPlannerError, InputError, OptionalDependencyError
from .scene import Scene, SceneOptions, build_scene

if TYPE_CHECKING:
    from ..robot.model import RobotModel
    from .episode import EpisodeView

__all__ = ["LiveViewer", "PortInUseError", "ViewerError", "serve", "HOST"]

HOST = "127.0.0.1"


class PortInUseError(InputError):
    """The requested port on 127.0.0.1 is taken."""


class ViewerError(HybridPlannerError):
    """The Meshcat server could not be started or stopped answering."""


def _check_port(name: str, port) -> int | None:
    if port is None:
        return None
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise InputError(name, f"expected a TCP port 1..65535 or None, got {port!r}")
    return port


class LiveViewer:
    """A running Meshcat server on 127.0.0.1 and a connection to it.

    Use :func:`serve`, or ``LiveViewer(port=...)`` then :meth:`show`. ``close()`` (or a ``with``
    block) stops the server.

    Attributes:
        url: the page to open, ``http://127.0.0.1:PORT/static/``.
        zmq_url: the server's ZeroMQ address (``tcp://127.0.0.1:PORT``).
        port: the web port.
    """

    def __init__(self, port: int | None = None, zmq_port: int | None = None, *, start_timeout: float = 30.0,
                 reply_timeout: float = 30.0):
        port = _check_port("port", port)
        zmq_port = _check_port("zmq_port", zmq_port)
        check_range("start_timeout", start_timeout, 0.0, lo_open=True)
        try:
            import meshcat  # noqa: F401
            import umsgpack  # noqa: F401
            import zmq
        except ImportError:
            raise OptionalDependencyError("meshcat", "viz") from None
        self._zmq = zmq
        self._reply_timeout_ms = int(reply_timeout * 1000)
        cmd = [sys.executable, "-m", "hybrid_planner.viz._server", "--parent", str(os.getpid())]
        if port is not None:
            cmd += ["--web-port", str(port)]
        if zmq_port is not None:
            cmd += ["--zmq-port", str(zmq_port)]
        env = dict(os.environ)
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True)
        self._socket: Any = None
        try:
            info = self._read_hello(start_timeout)
            if "error" in info:
                field, used = info.get("field", "port"), info.get("port")
                if field in ("port", "zmq_port") and used is not None and "in use" in info["error"].lower():
                    flag = "--port" if field == "port" else "--zmq-port"
                    raise PortInUseError(field, f"{HOST}:{used} is already in use; choose another ({flag}) "
                                                f"or leave it out to take the first free port")
                raise ViewerError(f"the Meshcat server did not start: {info['error']}")
            self.zmq_url: str = info["zmq_url"]
            self.url: str = info["web_url"]
            self.port: int = int(self.url.rsplit(":", 1)[1].split("/")[0])
            self._connect()
        except BaseException:
            self.close()
            raise

    def _read_hello(self, timeout: float) -> dict:
        proc = self._proc
        assert proc is not None and proc.stdout is not None  # started with stdout=PIPE, not closed yet
        out = proc.stdout
        deadline = time.monotonic() + timeout
        buf = b""
        while not buf.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0:
                raise ViewerError(f"the Meshcat server did not answer within {timeout:g} s")
            ready, _, _ = select.select([out], [], [], min(left, 0.5))
            if ready:
                chunk = os.read(out.fileno(), 4096)
                if not chunk:
                    code = proc.poll()
                    raise ViewerError(f"the Meshcat server exited before it started (exit code {code})")
                buf += chunk
        out.close()
        try:
            return json.loads(buf.decode("utf-8").strip().splitlines()[0])
        except (ValueError, IndexError):
            raise ViewerError(f"the Meshcat server said something unexpected: {buf[:200]!r}") from None

    def _connect(self):
        zmq = self._zmq
        ctx = zmq.Context.instance()
        s = ctx.socket(zmq.REQ)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.RCVTIMEO, self._reply_timeout_ms)
        s.setsockopt(zmq.SNDTIMEO, self._reply_timeout_ms)
        s.connect(self.zmq_url)
        self._socket = s

    # ------------------------------------------------------------------ sending
    def send(self, cmd: dict) -> None:
        """Send one lowered Meshcat command (see :mod:`hybrid_planner.viz.scene`)."""
        import umsgpack

        if self._socket is None:
            raise ViewerError("the viewer is closed")
        try:
            self._socket.send_multipart([cmd["type"].encode("utf-8"), cmd.get("path", "").encode("utf-8"),
                                         umsgpack.packb(cmd)])
            reply = self._socket.recv()
        except self._zmq.error.Again:
            raise ViewerError(f"the Meshcat server at {self.zmq_url} stopped answering") from None
        if reply != b"ok":
            raise ViewerError(f"the Meshcat server refused a {cmd['type']} command: {reply[:200]!r}")

    def show(self, view_or_scene: EpisodeView | Scene, options: SceneOptions | None = None, *,
             robot: RobotModel | None = None) -> Scene:
        """Clear the viewer's episode and show ``view_or_scene`` (an EpisodeView or a built Scene)."""
        scene = view_or_scene if isinstance(view_or_scene, Scene) else build_scene(view_or_scene, options, robot=robot)
        self.send({"type": "delete", "path": "/meshcat"})
        for cmd in scene.commands:
            self.send(cmd)
        return scene

    # ------------------------------------------------------------------ lifetime
    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def wait(self) -> None:
        """Block until the server exits or Ctrl-C."""
        while self.running:
            time.sleep(0.5)

    def close(self) -> None:
        """Disconnect and stop the server (idempotent)."""
        if self._socket is not None:
            self._socket.close(0)
            self._socket = None
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if proc is not None and proc.stdout is not None and not proc.stdout.closed:
            proc.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"LiveViewer(url={getattr(self, 'url', None)!r}, running={self.running})"


def serve(view_or_scene: EpisodeView | Scene, *, port: int | None = None, zmq_port: int | None = None,
          options: SceneOptions | None = None, open_browser: bool = False,
          robot: RobotModel | None = None) -> LiveViewer:
    """Start a Meshcat server on 127.0.0.1, show the episode, return the running viewer.

    Args:
        view_or_scene: an :class:`~hybrid_planner.viz.episode.EpisodeView` or a built :class:`Scene`.
        port: web port (default: first free from 7000); a taken port raises :class:`PortInUseError`.
        zmq_port: ZeroMQ port (default: first free from 6000).
        options: what to draw.
        open_browser: open the page in the default browser.
    """
    scene = view_or_scene if isinstance(view_or_scene, Scene) else build_scene(view_or_scene, options, robot=robot)
    viewer = LiveViewer(port=port, zmq_port=zmq_port)
    try:
        viewer.show(scene)
    except BaseException:
        viewer.close()
        raise
    if open_browser:
        import webbrowser

        webbrowser.open(viewer.url, new=2)
    return viewer
