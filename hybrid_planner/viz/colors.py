"""The colours of the viewer (documented in docs/viz.md; one place to change them).

Colours are ``0xRRGGBB`` ints (what three.js materials take); :func:`hex_color` gives the
``#rrggbb`` string for HTML legends.
"""

from __future__ import annotations

__all__ = ["COLORS", "OPACITY", "PATH_KINDS", "BACKGROUND", "hex_color"]

#: End-effector path kinds, in drawing order.
PATH_KINDS: tuple[str, ...] = ("ground_truth", "proposal", "refined", "executed")

COLORS: dict[str, int] = {
    # end-effector paths
    "proposal": 0xFF8C1A,      # orange: the diffusion model's proposal
    "refined": 0x2ECC40,       # green: after the QP refinement
    "executed": 0x2F7FFF,      # blue: what the robot actually did (simulation)
    "ground_truth": 0xB8B8B8,  # grey: the expert's trajectory from the dataset
    # robots and spheres
    "robot_light": 0xE8EAED,   # Panda white (visual meshes keep their own light/dark parts)
    "robot_collision_mesh": 0xE8EAED,
    "robot_spheres": 0xF2C230,  # yellow, translucent
    "ghost_spheres": 0xB06CE0,  # purple, translucent
    "ghost_mesh": 0xB06CE0,     # purple, translucent (a real second Panda under rotate_180)
    "ghost_forecast": 0xF06292,  # pink, translucent: the other arm at forecast steps (show_plan)
    "collision": 0xFF1F1F,      # red: spheres of a colliding pair, and the link between them
    # scene
    "target_x": 0xFF3030, "target_y": 0x30D030, "target_z": 0x3070FF,  # target frame axes
    "active_target": 0xFFFFFF,
    "obstacle": 0x8D6E63,       # static sphere obstacles (brown)
    "bar": 0x8D6E63,            # the static bar between the areas
    "area_pick": 0x26A69A,      # teal
    "area_place": 0xFFB74D,     # amber
    "area": 0x90A4AE,
    "floor_grid": 0x7A8494,
}

OPACITY: dict[str, float] = {
    "robot_spheres": 0.35,
    "ghost_spheres": 0.45,
    "ghost_mesh": 0.55,
    "ghost_forecast": 0.35,
    "active_target": 0.25,
    "area": 0.35,
    "collision": 0.8,
}

#: Page background gradient (top, bottom), CSS colours — a dark slate, so that the white robot
#: and every path colour stand out. (The live viewer keeps Meshcat's own sky gradient.)
BACKGROUND: tuple[str, str] = ("#464e5c", "#12161e")


def hex_color(c: int) -> str:
    """``0xRRGGBB`` -> ``"#rrggbb"``."""
    return f"#{int(c) & 0xFFFFFF:06x}"
