"""MuJoCo scene helpers of the envs built from MJCF (ant_multimodal, maze; kitchen renders with them too): goal
markers, walls, and render settings for software OpenGL."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco

# Marker colours of goals 0..3 in rendered frames (red, green, blue, yellow).
GOAL_COLOURS = ((1.0, 0.2, 0.2, 0.6), (0.2, 0.8, 0.2, 0.6), (0.2, 0.4, 1.0, 0.6), (0.9, 0.8, 0.1, 0.6))


def add_goal_markers(spec: mujoco.MjSpec, goals: Sequence[Sequence[float]], radius: float,
                     rgba: Sequence[Sequence[float]]) -> None:
    """Flat, non-colliding discs of the reach radius at the goal points, so rendered videos show the goals."""
    for i, (goal, colour) in enumerate(zip(goals, rgba, strict=True)):
        spec.worldbody.add_site(name=f"goal_{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                pos=[goal[0], goal[1], 0.0], size=[radius, 0.005, 0.0], rgba=list(colour))


def add_walls(spec: mujoco.MjSpec, boxes: Sequence[tuple[Sequence[float], Sequence[float]]],
              friction: Sequence[float] = (1.0, 0.005, 0.0001), rgba: Sequence[float] = (0.4, 0.4, 0.4, 1.0)) -> None:
    """Colliding box walls, each given as (centre xyz, half-sizes xyz); MuJoCo's default friction unless given."""
    for i, (pos, size) in enumerate(boxes):
        spec.worldbody.add_geom(name=f"wall_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(size),
                                friction=list(friction), rgba=list(rgba), contype=1, conaffinity=1)


def fast_render_settings(model: mujoco.MjModel) -> None:
    """No shadows or reflections: software-GL frames get 4-13x cheaper (research/envs.md §2)."""
    model.vis.quality.shadowsize = 0
    model.mat_reflectance[:] = 0.0
