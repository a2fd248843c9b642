"""The campus route: 468 true scan poses on a closed loop around the inner buildings.

The robot drives once counter-clockwise around the road ring (:data:`~.campus_world.ROAD`),
weaving up to half a metre either side of the centreline, with a step between scans that varies
smoothly (about 0.25-0.5 m), and stops about a metre short of where it started (the loop
closes). At every stop its z axis is the ground normal (plus a little vibration), so roll and
pitch follow the ground patches; the sensor sits :data:`SCANNER_HEIGHT` above the ground.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..geometry import make_pose, rot_x, rot_y
from .campus_world import CampusWorld, road_centreline

Array = NDArray[np.float64]

#: the scans of the default sequence (the Hannover set has 468)
DEFAULT_SCANS = 468
#: height of the sensor above the ground (m)
SCANNER_HEIGHT = 1.1
#: where the loop ends: this far (m of road) before the start
LOOP_GAP = 1.0


def route_poses(world: CampusWorld, n_scans: int = DEFAULT_SCANS, seed: int = 0) -> Array:
    """True sensor poses ``(n_scans, 4, 4)`` in the world frame.

    The loop always has ``max(n_scans, DEFAULT_SCANS)`` stops, so a short sequence (say 40 scans)
    is the beginning of the default one. ``seed`` only draws the small attitude vibration.
    """
    loop = max(int(n_scans), DEFAULT_SCANS)
    road = road_centreline(20000)
    seg = np.linalg.norm(np.roll(road, -1, axis=0) - road, axis=1)
    s_road = np.concatenate([[0.0], np.cumsum(seg)])
    closed = np.vstack([road, road[:1]])
    k = np.arange(loop - 1)
    weights = 1.0 + 0.2 * np.sin(2 * np.pi * k / 61.0) + 0.1 * np.sin(2 * np.pi * k / 17.0 + 1.0)
    steps = weights / weights.sum() * (s_road[-1] - LOOP_GAP)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    xy = np.column_stack([np.interp(s, s_road, closed[:, 0]), np.interp(s, s_road, closed[:, 1])])
    ahead = np.column_stack([np.interp(s + 0.5, s_road, closed[:, 0], period=s_road[-1]),
                             np.interp(s + 0.5, s_road, closed[:, 1], period=s_road[-1])])
    tangent = ahead - xy
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    xy = xy + (0.5 * np.sin(2 * np.pi * s / 37.0))[:, None] * left  # weave about the centreline
    heading = np.arctan2(tangent[:, 1], tangent[:, 0]) + np.deg2rad(4.0) * np.cos(2 * np.pi * s / 37.0)
    up = world.ground_normal(xy[:, 0])
    fwd = np.column_stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)])
    x_axis = fwd - (fwd * up).sum(axis=1, keepdims=True) * up
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis = np.cross(up, x_axis)
    R = np.stack([x_axis, y_axis, up], axis=-1)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CA7]))
    vib = np.deg2rad(0.3) * rng.standard_normal((loop, 2))
    R = R @ rot_y(vib[:, 1]) @ rot_x(vib[:, 0])
    ground = np.column_stack([xy, world.ground_height(xy[:, 0], xy[:, 1])])
    position = ground + SCANNER_HEIGHT * R[:, :, 2]
    return make_pose(R, position)[:n_scans]
