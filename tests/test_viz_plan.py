"""hybrid_planner.viz.show_plan: one plan() call as a page (or live), checked on a real plan."""

from __future__ import annotations

import base64
import html as html_mod
import json
import socket
import urllib.request

import numpy as np
import pytest

pytest.importorskip("meshcat")
umsgpack = pytest.importorskip("umsgpack")

from hybrid_planner import Observation, Planner  # noqa: E402
from hybrid_planner.datasets import load_dataset  # noqa: E402
from hybrid_planner.errors import InputError, OptionalDependencyError, ShapeError  # noqa: E402
from hybrid_planner.robot.limits import STEPS_PER_PHASE  # noqa: E402
from hybrid_planner.viz import plan_view, show_plan  # noqa: E402

T = 8  # plan at step 8 of the place phase of dataset episode 32: the proposal runs into the forecast


@pytest.fixture(scope="module")
def planned():
    ds = load_dataset("collision_avoidance")
    obs = Observation.from_history(ds.history(32, 1, t=T))
    result = Planner(deadline_s=None).plan(obs)  # no deadline: the same plan on a loaded machine
    return obs, result


def _page(path):
    text = path.read_text(encoding="utf-8")
    blob = text.split("var HP_COMMANDS = [\n", 1)[1].split("\n];", 1)[0]
    cmds = [umsgpack.unpackb(base64.b64decode(s.strip().strip(",").strip('"'))) for s in blob.split(",\n")]
    meta = json.loads(text.split("var HP = ", 1)[1].split(";\n", 1)[0])
    return text, cmds, meta


def test_show_plan_writes_a_page_of_the_plan(planned, tmp_path):
    obs, result = planned
    rep = show_plan(obs, result, html=tmp_path / "sub" / "plan.html")
    text, cmds, meta = _page(tmp_path / "sub" / "plan.html")
    assert rep.n_bytes == len(text.encode("utf-8"))
    # the verdict, as text: status, certified / safe, the certificate's assumption, the forecast
    assert f"<title>plan() at step {T}: {result.status}</title>" in text
    assert f"status: {result.status} · certified: {'yes' if result.certified else 'no'}" in text
    assert html_mod.escape("under: " + str(result.certificate.assumption)) in text
    assert result.forecast and f"forecast: {result.forecast}" in text
    # one frame per phase step, each saying what it is
    assert meta["n_steps"] == STEPS_PER_PHASE and len(meta["steps"]) == STEPS_PER_PHASE
    last = result.certificate.assumption.last_step
    assert meta["steps"][T]["note"].startswith("executed")
    assert meta["steps"][T + 1]["note"].startswith("planned, inside the certified horizon")
    assert meta["steps"][last + 1]["note"].startswith("planned, beyond the certified horizon")
    # the clearance per step is the certificate's: to every sphere planned against
    inside = [meta["steps"][s]["clearance"] for s in range(T, last + 1)]
    assert min(inside) == pytest.approx(result.certificate.min_clearance_m, abs=2e-3)
    # the other arm: 61 spheres as seen (steps 0..T), the same 61 as forecast after, each set shown at its steps
    objs = [c["path"] for c in cmds if c["type"] == "set_object"]
    n_ghost = obs.ghost_spheres.shape[1]
    assert sum(p.startswith("/meshcat/ghost/spheres/") for p in objs) == n_ghost
    assert sum(p.startswith("/meshcat/ghost/forecast/") for p in objs) == n_ghost
    clips = {a["path"]: {t["name"]: t for t in a["clip"]["tracks"]} for a in cmds[-1]["animations"]}
    seen, fc = clips["/meshcat/ghost/spheres"][".visible"], clips["/meshcat/ghost/forecast"][".visible"]
    assert list(np.frombuffer(seen["times"].data, "<f4")[:2]) == [0.0, T + 1] and seen["values"][:2] == [True, False]
    assert fc["values"][:2] == [False, True]
    # the forecast spheres move as result.obstacles says
    pos = np.frombuffer(clips["/meshcat/ghost/forecast/s20"][".position"]["values"].data, "<f4").reshape(-1, 3)
    assert np.allclose(pos, result.obstacles[:, 20, :3], atol=1e-5)
    # proposal, refined plan and executed rows as trails; a chart of both clearances with the margin
    for kind in ("proposal", "refined", "executed"):
        assert any(p.startswith(f"/meshcat/paths/{kind}/") for p in objs), kind
    assert 'data-kind="refined"' in text and 'data-kind="proposal"' in text and 'id="hp-cursor"' in text
    assert f'data-window="{T}-{last}"' in text
    # the proposal collides with the forecast inside the horizon, the refined plan does not
    view = plan_view(obs, result)
    prop, plan = view.clearance_curves["proposal"], view.clearance_curves["refined"]
    assert prop[T:last + 1].min() < 0 < plan[T + 1:last + 1].min()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_show_plan_live_serves_the_same_scene(planned):
    obs, result = planned
    with show_plan(obs, result, port=_free_port()) as viewer:
        assert viewer.url.startswith("http://127.0.0.1:")
        assert urllib.request.urlopen(viewer.url, timeout=10).status == 200


def test_show_plan_bad_input_gets_typed_errors(planned, tmp_path):
    obs, result = planned
    with pytest.raises(InputError, match=r"result: expected a PlanResult"):
        show_plan(obs, result.q, html=tmp_path / "x.html")
    with pytest.raises(InputError, match=r"obs: expected the Observation"):
        show_plan(result, result, html=tmp_path / "x.html")
    other = Observation.from_history(load_dataset("collision_avoidance").history(32, 0, t=T))
    with pytest.raises(InputError, match=r"result: was not planned from this observation"):
        show_plan(other, result, html=tmp_path / "x.html")
    with pytest.raises(InputError, match=r"html: expected a file path"):
        show_plan(obs, result, html=3)
    from dataclasses import replace

    with pytest.raises(ShapeError, match=r"result.obstacles"):
        show_plan(obs, replace(result, obstacles=result.obstacles[:5]), html=tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def test_show_plan_without_meshcat_names_the_extra(planned, without_meshcat):
    with pytest.raises(OptionalDependencyError, match=r"pip install 'hybrid-planner\[viz\]'"):
        show_plan(*planned, html="never.html")
