"""Shared pieces for tasks that put cubes into bins."""

from __future__ import annotations

import numpy as np

from sim.tasks.predicates import in_box, released
from sim.objects import COLORS, add_bin, add_free_box

CUBE_HALF = 0.02
BIN_INNER = (0.055, 0.055)
BIN_HEIGHT = 0.04


def add_cube(spec, name: str, color: str) -> None:
    add_free_box(spec, name, (CUBE_HALF,) * 3, COLORS[color])


def add_color_bin(spec, name: str, color: str) -> None:
    # Placed at reset by moving the body (bins are static: bodies without joints); see move_bin.
    add_bin(spec, name, (0.0, 0.0), BIN_INNER, BIN_HEIGHT, rgba=COLORS[color])


def move_bin(state, name: str, xy) -> None:
    b = state.model.body(name).id
    state.model.body_pos[b][:2] = xy


def cube_in_bin(s, cube: str, bin_name: str) -> bool:
    c = s.body_pos(bin_name)
    return (
        in_box(s, cube, c, (BIN_INNER[0] - 0.01, BIN_INNER[1] - 0.01), c[2] + BIN_HEIGHT + 0.01)
        and released(s, cube)
        and s.body_speed(cube) < 0.05
    )
