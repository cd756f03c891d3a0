"""One colour per robot, the same in every figure and in the Foxglove scene (matplotlib's tab10)."""

from __future__ import annotations

ROBOT_PALETTE_HEX = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


def robot_colour_hex(robot_id: int) -> str:
    return ROBOT_PALETTE_HEX[int(robot_id) % len(ROBOT_PALETTE_HEX)]


def robot_colour_rgb(robot_id: int) -> tuple[float, float, float]:
    """(r, g, b) in [0, 1]."""
    code = robot_colour_hex(robot_id)
    return tuple(int(code[k : k + 2], 16) / 255.0 for k in (1, 3, 5))
