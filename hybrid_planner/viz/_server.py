"""The Meshcat server process of the live viewer, bound to 127.0.0.1 only (internal).

Run by :mod:`hybrid_planner.viz.live` as ``python -m hybrid_planner.viz._server``. It prints
one JSON line — ``{"zmq_url": ..., "web_url": ...}`` or ``{"error": ..., "field": ..., "port": ...}``
— then serves until killed. Meshcat's own server binds its web port on every interface when
asked to pick one; here both sockets are bound to the loopback address.
"""

from __future__ import annotations

import argparse
import json
import sys

HOST = "127.0.0.1"


def _bridge_class():
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            app.listen = lambda port, **kw: listen(port, address=HOST, **kw)
            return app

    return LoopbackBridge


def _watch_parent(pid: int) -> None:
    """Exit when the process that started the server is gone (killed without closing it)."""
    import os
    import threading
    import time

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != pid:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hybrid_planner.viz._server")
    p.add_argument("--web-port", type=int, default=None)
    p.add_argument("--zmq-port", type=int, default=None)
    p.add_argument("--parent", type=int, default=None, help="exit when this process is gone")
    args = p.parse_args(argv)
    if args.parent:
        _watch_parent(args.parent)
    try:
        import zmq

        Bridge = _bridge_class()
    except ImportError as exc:
        print(json.dumps({"error": f"meshcat is not installed ({exc})", "field": "meshcat"}), flush=True)
        return 4
    zmq_url = None if args.zmq_port is None else f"tcp://{HOST}:{args.zmq_port}"
    try:
        bridge = Bridge(zmq_url=zmq_url, host=HOST, port=args.web_port)
    except zmq.error.ZMQError as exc:
        print(json.dumps({"error": str(exc), "field": "zmq_port", "port": args.zmq_port}), flush=True)
        return 3
    except OSError as exc:
        print(json.dumps({"error": str(exc), "field": "port", "port": args.web_port}), flush=True)
        return 3
    print(json.dumps({"zmq_url": bridge.zmq_url, "web_url": bridge.web_url}), flush=True)
    sys.stdout = sys.stderr  # nothing more on the pipe the parent reads once
    bridge.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
