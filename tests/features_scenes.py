"""Synthetic scans for the plane-extraction tests: ray-cast rectangles, floors and clutter.

A scanner at the origin casts an organized grid of rays (rows = elevation, cols = azimuth) at a
scene of planar rectangles (walls, ground) and non-planar clutter (vertical cylinders for trunks and
people, ellipsoids for cars and bushes, volumetric scatter for tree crowns). The nearest hit wins
(true occlusion); range noise is added along each beam; rays with no hit within range are invalid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Rect:
    """A rectangle: centre c, in-plane unit axes u, v, half-extents a, b."""

    c: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: float
    b: float

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)


@dataclass
class Cylinder:
    """A vertical cylinder: axis through (x, y), radius r, from z0 to z1."""

    x: float
    y: float
    r: float
    z0: float
    z1: float


@dataclass
class Ellipsoid:
    """An axis-aligned ellipsoid: centre c, semi-axes s; ``jitter`` > 0 makes it a leafy volume."""

    c: np.ndarray
    s: np.ndarray
    jitter: float = 0.0


@dataclass
class Scene:
    rects: list[Rect] = field(default_factory=list)
    cylinders: list[Cylinder] = field(default_factory=list)
    ellipsoids: list[Ellipsoid] = field(default_factory=list)


@dataclass
class SyntheticScan:
    points: np.ndarray          # (N, 3) valid points in grid order
    grid_shape: tuple[int, int]
    valid: np.ndarray           # (rows*cols,) bool
    truth: np.ndarray           # (N,) index of the rectangle hit, -1 for clutter
    planes: np.ndarray          # (R, 4) true [n, d] of each rectangle, oriented toward the sensor


def rect_from_corners(p0, p1, p2) -> Rect:
    """Rectangle with corner p0 and edges p0→p1, p0→p2 (perpendicular)."""
    p0, p1, p2 = (np.asarray(p, float) for p in (p0, p1, p2))
    e1, e2 = p1 - p0, p2 - p0
    a, b = np.linalg.norm(e1) / 2, np.linalg.norm(e2) / 2
    return Rect(p0 + (e1 + e2) / 2, e1 / (2 * a), e2 / (2 * b), a, b)


def ray_directions(rows: int, cols: int, el_range=(-50.0, 40.0), az_range=(-180.0, 180.0)) -> np.ndarray:
    el = np.radians(np.linspace(*el_range, rows))
    az = np.radians(np.linspace(*az_range, cols, endpoint=az_range[1] - az_range[0] < 360))
    E, A = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


def cast(scene: Scene, dirs: np.ndarray, max_range: float, rng: np.random.Generator):
    """Nearest hit distance and object id per ray (rects 0..R-1, clutter -1, no hit: inf)."""
    n = len(dirs)
    best = np.full(n, np.inf)
    ident = np.full(n, -2, dtype=int)
    for k, r in enumerate(scene.rects):
        nr = dirs @ r.normal
        with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to the plane: inf · 0
            t = (r.c @ r.normal) / nr
            p = t[:, None] * dirs - r.c
        hit = (t > 0) & (np.abs(p @ r.u) <= r.a) & (np.abs(p @ r.v) <= r.b) & (t < best)
        best[hit], ident[hit] = t[hit], k
    for c in scene.cylinders:
        dx, dy = dirs[:, 0], dirs[:, 1]
        A = dx * dx + dy * dy
        B = -2 * (dx * c.x + dy * c.y)
        C = c.x**2 + c.y**2 - c.r**2
        disc = B * B - 4 * A * C
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-B - np.sqrt(disc)) / (2 * A)
        z = t * dirs[:, 2]
        hit = (disc > 0) & (t > 0) & (z >= c.z0) & (z <= c.z1) & (t < best)
        best[hit], ident[hit] = t[hit], -1
    for e in scene.ellipsoids:
        d = dirs / e.s
        o = -e.c / e.s
        A = np.einsum("ij,ij->i", d, d)
        B = 2 * d @ o
        C = o @ o - 1
        disc = B * B - 4 * A * C
        with np.errstate(invalid="ignore"):
            t = (-B - np.sqrt(disc)) / (2 * A)
        if e.jitter > 0:
            t = t + rng.uniform(0, e.jitter, n)
        hit = (disc > 0) & (t > 0) & (t < best)
        best[hit], ident[hit] = t[hit], -1
    best[best > max_range] = np.inf
    return best, ident


def scan_scene(
    scene: Scene, rows: int = 90, cols: int = 220, noise: float = 0.02, max_range: float = 30.0,
    seed: int = 0, el_range=(-50.0, 40.0), az_range=(-180.0, 180.0),
) -> SyntheticScan:
    rng = np.random.default_rng(seed)
    dirs = ray_directions(rows, cols, el_range, az_range)
    t, ident = cast(scene, dirs, max_range, rng)
    valid = np.isfinite(t)
    t = t + rng.normal(0.0, noise, len(t))
    pts = t[valid, None] * dirs[valid]
    planes = []
    for r in scene.rects:
        n = r.normal
        d = -n @ r.c
        if d < 0:
            n, d = -n, -d
        planes.append(np.r_[n, d])
    return SyntheticScan(pts, (rows, cols), valid, ident[valid], np.array(planes))


def courtyard(seed: int = 0) -> Scene:
    """A 24 m × 32 m courtyard seen from 1 m above the ground, with trees, people, a car, a bush.

    Planes: ground, four façades, a free-standing 6 m × 2.5 m wall panel.
    """
    rng = np.random.default_rng(seed)
    h = -1.0
    x0, x1, y0, y1, top = -9.0, 15.0, -12.0, 20.0, 7.0
    rects = [
        rect_from_corners([x0, y0, h], [x1, y0, h], [x0, y1, h]),          # ground
        rect_from_corners([x1, y0, h], [x1, y1, h], [x1, y0, top]),        # +x façade
        rect_from_corners([x0, y0, h], [x0, y1, h], [x0, y0, top]),        # -x façade
        rect_from_corners([x0, y1, h], [x1, y1, h], [x0, y1, top]),        # +y façade
        rect_from_corners([x0, y0, h], [x1, y0, h], [x0, y0, top]),        # -y façade
        rect_from_corners([2.0, 6.0, h], [2.0 + 6 * np.cos(0.5), 6.0 + 6 * np.sin(0.5), h],
                          [2.0, 6.0, h + 2.5]),                            # free-standing panel
    ]
    cylinders, ellipsoids = [], []
    for tx, ty in [(6.0, -4.0), (-4.0, 8.0), (9.0, 12.0)]:
        cylinders.append(Cylinder(tx, ty, 0.2, h, h + 2.5))               # trunk
        ellipsoids.append(Ellipsoid(np.array([tx, ty, h + 4.0]), np.array([1.8, 1.8, 1.6]), 0.8))
    for px, py in rng.uniform([-6, -8], [10, -1], size=(3, 2)):
        cylinders.append(Cylinder(px, py, 0.25, h, h + 1.75))             # people
    ellipsoids.append(Ellipsoid(np.array([-3.0, -5.0, h + 0.7]), np.array([2.2, 0.9, 0.75])))  # car
    ellipsoids.append(Ellipsoid(np.array([5.0, 3.0, h + 0.5]), np.array([0.8, 0.8, 0.6]), 0.4))  # bush
    return Scene(rects, cylinders, ellipsoids)


def corridor() -> Scene:
    """An indoor corridor 2.4 m wide, 3 m high, floor at -0.5 m, with a door recess."""
    h, top = -0.5, 2.5
    rects = [
        rect_from_corners([-2, -1.2, h], [12, -1.2, h], [-2, 1.2, h]),       # floor
        rect_from_corners([-2, -1.2, top], [12, -1.2, top], [-2, 1.2, top]),  # ceiling
        rect_from_corners([-2, -1.2, h], [12, -1.2, h], [-2, -1.2, top]),    # right wall
        rect_from_corners([-2, 1.2, h], [12, 1.2, h], [-2, 1.2, top]),       # left wall
        rect_from_corners([12, -1.2, h], [12, 1.2, h], [12, -1.2, top]),     # end wall
    ]
    return Scene(rects, [Cylinder(4.0, 0.6, 0.2, h, h + 1.8)], [])
