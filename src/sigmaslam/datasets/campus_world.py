"""The synthetic Hannover-like campus: buildings, sloped ground and clutter, as true planes and solids.

World frame: right-handed, metres, z up. The drivable area is about 60 m × 30 m (x from 0 to 64,
y from 0 to 32), ringed by a road the robot drives around. Inside the ring two buildings (B1, B2)
stand either side of a courtyard; outside it, buildings on every side (S1 and S2 share one façade
plane 12 m apart, as do B1 and B2; N3 and E1 are turned off the axes). The ground is four planar
patches with small tilts (piecewise linear in x, one cross slope in y), so the robot's roll and
pitch change gently. Clutter is non-planar: trees (cylinder trunk + spherical crown), parked cars
(a low box body with ellipsoid cabin, bumpers and wheels), people (thin cylinder + head), lamp
posts and bushes, placed by a seeded generator away from the road and the buildings. A car's body
is a box, so its side faces and top are exact planes: they are listed as true planes (kind
``car``, ids in the car's clutter entry ``planes``); the curved parts are clutter.

Every true plane ``nᵀx + d = 0`` (``‖n‖ = 1``, n pointing out of the solid, into free space) is
listed with its id, kind (facade / ground / wall / roof / car), polygon and coplanar group; clutter
objects are listed with their parts. Ray labels are plane ids (0, 1, ...) or clutter ids
(:data:`CLUTTER_ID0` + k).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .raycast import Scene

Array = NDArray[np.float64]

#: clutter objects are labelled CLUTTER_ID0, CLUTTER_ID0 + 1, ...
CLUTTER_ID0 = 1000
#: label of a box face that is never visible (below ground)
HIDDEN = -2

#: the road ring the robot drives: a rectangle with rounded corners (x0, y0, x1, y1, corner radius)
ROAD = (2.0, 2.0, 62.0, 30.0, 4.0)

# name, x range, y range, height above ground, yaw (deg) about the footprint centre
BUILDINGS: list[tuple[str, tuple[float, float], tuple[float, float], float, float]] = [
    ("B1", (9.0, 28.0), (9.0, 23.0), 12.0, 0.0),
    ("B2", (36.0, 55.0), (9.0, 23.0), 10.0, 0.0),
    ("S1", (-2.0, 26.0), (-10.0, -3.0), 14.0, 0.0),
    ("S2", (38.0, 66.0), (-10.0, -3.0), 9.0, 0.0),
    ("N1", (-4.0, 22.0), (35.0, 44.0), 15.0, 0.0),
    ("N2", (27.0, 40.0), (36.0, 44.0), 8.0, 0.0),
    ("N3", (45.0, 63.0), (36.0, 44.0), 12.0, 8.0),
    ("W1", (-12.0, -4.0), (4.0, 28.0), 13.0, 0.0),
    ("E1", (67.0, 75.0), (0.0, 26.0), 11.0, 3.0),
]
# a low wall in the courtyard mouth: name, x range, y range, height
WALLS = [("courtyard wall", (30.0, 34.0), (24.2, 24.5), 1.2)]

# ground: z = a + b (x - x_lo) + GROUND_CROSS_SLOPE · y on x_lo <= x < x_hi (continuous at the seams)
GROUND_CROSS_SLOPE = 0.005
GROUND_SLOPES = [(-np.inf, 18.0, 0.0), (18.0, 38.0, 0.025), (38.0, 52.0, -0.015), (52.0, np.inf, 0.0)]
GROUND_BOUNDS = (-25.0, 90.0, -25.0, 57.0)  # extent written to world.json (x0, x1, y0, y1)
BUILDING_BASE = -2.0  # buildings reach below the lowest ground


@dataclass
class CampusWorld:
    """The campus as true planes, clutter objects and a ray-casting :class:`Scene`."""

    scene: Scene
    planes: list[dict] = field(default_factory=list)
    clutter: list[dict] = field(default_factory=list)
    ground_patches: list[tuple[float, float, float, float]] = field(default_factory=list)  # x_lo, x_hi, a, b

    def ground_height(self, x: Array, y: Array) -> Array:
        """Height of the ground at ``(x, y)`` (vectorized)."""
        x = np.asarray(x, dtype=float)
        z = np.zeros_like(x)
        for lo, hi, a, b in self.ground_patches:
            m = (x >= lo) & (x < hi)
            z = np.where(m, a + b * (x - (lo if np.isfinite(lo) else 0.0)), z)
        return z + GROUND_CROSS_SLOPE * np.asarray(y, dtype=float)

    def ground_normal(self, x: Array) -> Array:
        """Upward unit normal of the ground patch under ``x`` (``(..., 3)``)."""
        x = np.asarray(x, dtype=float)
        slope = np.zeros_like(x)
        for lo, hi, _, b in self.ground_patches:
            slope = np.where((x >= lo) & (x < hi), b, slope)
        n = np.stack([-slope, np.full_like(slope, -GROUND_CROSS_SLOPE), np.ones_like(slope)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def to_json(self) -> dict:
        """The content of ``world.json``."""
        return {
            "frame": "right-handed world frame, metres, z up; planes n.x + d = 0, n out of the solid",
            "area": {"x": [0.0, 64.0], "y": [0.0, 32.0]},
            "labels": {
                "planes": "label = plane id",
                "clutter": f"label = clutter id (>= {CLUTTER_ID0})",
                "no_return": -1,
                "hidden": HIDDEN,
            },
            "planes": self.planes,
            "clutter": self.clutter,
        }


def _ground_patches() -> list[tuple[float, float, float, float]]:
    patches, z = [], 0.0
    for lo, hi, b in GROUND_SLOPES:
        patches.append((lo, hi, z, b))
        if np.isfinite(lo) and np.isfinite(hi):
            z += b * (hi - lo)
    return patches


def _plane_entry(pid: int, kind: str, name: str, n: Array, point: Array, polygon: Array) -> dict:
    """A ``world.json`` plane; the polygon is turned counter-clockwise as seen from the side n faces."""
    n = n / np.linalg.norm(n)
    if np.cross(polygon, np.roll(polygon, -1, axis=0)).sum(axis=0) @ n < 0.0:  # Newell's normal
        polygon = polygon[::-1]
    return {
        "id": pid,
        "kind": kind,
        "name": name,
        "n": n.tolist(),
        "d": float(-n @ point),
        "polygon": np.round(polygon, 6).tolist(),
        "area": float(_polygon_area(polygon)),
    }


def _polygon_area(poly: Array) -> float:
    cross = np.cross(poly, np.roll(poly, -1, axis=0)).sum(axis=0)
    return 0.5 * float(np.linalg.norm(cross))


class _Builder:
    """Collects primitives and plane / clutter entries while the world is laid out."""

    def __init__(self, world: CampusWorld):
        self.world = world
        self.boxes: list[tuple[Array, Array, float, list[int]]] = []
        self.cyls: list[tuple[Array, float, Array, int]] = []
        self.ells: list[tuple[Array, Array, float, int]] = []
        self.ground: list[tuple[int, float, float]] = []  # plane id, x_lo, x_hi

    def plane(self, kind: str, name: str, n: Array, point: Array, polygon: Array) -> int:
        pid = len(self.world.planes)
        self.world.planes.append(_plane_entry(pid, kind, name, n, point, polygon))
        return pid

    def solid_box(self, kind: str, name: str, xr, yr, top: float, yaw_deg: float) -> None:
        """A building or wall: a box whose vertical faces (and roof) become listed planes."""
        yaw = np.deg2rad(yaw_deg)
        cx, cy = 0.5 * (xr[0] + xr[1]), 0.5 * (yr[0] + yr[1])
        hx, hy = 0.5 * (xr[1] - xr[0]), 0.5 * (yr[1] - yr[0])
        c, s = np.cos(yaw), np.sin(yaw)
        ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        centre = np.array([cx, cy, 0.0])
        labels = []
        for axis_vec, half, other_vec, other_half, tag in ((ex, hx, ey, hy, "x"), (ey, hy, ex, hx, "y")):
            for sign in (-1.0, 1.0):
                n = sign * axis_vec
                mid = centre + sign * half * axis_vec
                a = mid - other_half * other_vec * sign
                b = mid + other_half * other_vec * sign
                za, zb = self.world.ground_height(a[0], a[1]), self.world.ground_height(b[0], b[1])
                poly = np.array([[a[0], a[1], za], [b[0], b[1], zb], [b[0], b[1], top], [a[0], a[1], top]])
                side = {"x": ("west", "east"), "y": ("south", "north")}[tag][int(sign > 0)]
                labels.append(self.plane(kind, f"{name} {side}", n, mid, poly))
        corners = np.array(
            [centre + sx * hx * ex + sy * hy * ey for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        )
        roof = corners + np.array([0.0, 0.0, top])
        labels += [HIDDEN, self.plane("roof", f"{name} roof", np.array([0.0, 0.0, 1.0]), roof[0], roof)]
        zc = 0.5 * (BUILDING_BASE + top)
        self.boxes.append(
            (np.array([cx, cy, zc]), np.array([hx, hy, 0.5 * (top - BUILDING_BASE)]), yaw, labels)
        )

    def clutter(self, kind: str, parts: list[dict]) -> int:
        """A clutter object; its box parts (a car's body) are exact planes and are listed as such.

        A box's four side faces and its top become true planes of kind ``kind`` (a landmark on a
        car body is a landmark on a plane of the world, not clutter); their ids are the entry's
        ``planes``. The bottom faces the ground and is never seen (:data:`HIDDEN`). The curved
        parts (cabin, bumpers, wheels: ellipsoids) keep the clutter id.
        """
        cid = CLUTTER_ID0 + len(self.world.clutter)
        entry: dict = {"id": cid, "kind": kind, "parts": parts}
        self.world.clutter.append(entry)
        for p in parts:
            if p["shape"] == "box":
                labels = self.box_faces(kind, f"{kind} {cid - CLUTTER_ID0}",
                                        np.array(p["center"], dtype=float),
                                        np.array(p["half"], dtype=float), float(p["yaw"]))
                entry.setdefault("planes", []).extend(lab for lab in labels if lab != HIDDEN)
                self.boxes.append((np.array(p["center"]), np.array(p["half"]), np.deg2rad(p["yaw"]), labels))
            elif p["shape"] == "cylinder":
                self.cyls.append((np.array(p["center"]), p["radius"], np.array(p["z"]), cid))
            else:
                self.ells.append((np.array(p["center"]), np.array(p["axes"]), np.deg2rad(p["yaw"]), cid))
        return cid

    def box_faces(self, kind: str, name: str, centre: Array, half: Array, yaw_deg: float) -> list[int]:
        """List the side faces and the top of a box standing clear of the ground as true planes.

        ``centre`` and ``half`` sizes in the box frame turned by ``yaw_deg`` about the vertical;
        the face labels in the ray caster's order −x, +x, −y, +y, −z (:data:`HIDDEN`), +z, each
        normal out of the solid.
        """
        yaw = np.deg2rad(yaw_deg)
        c, s = np.cos(yaw), np.sin(yaw)
        axes = (np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0]))
        labels = []
        for i, side in ((0, "x"), (1, "y")):
            u, v = axes[1 - i] * half[1 - i], axes[2] * half[2]
            for sign in (-1.0, 1.0):
                n = sign * axes[i]
                mid = centre + sign * half[i] * axes[i]
                poly = np.array([mid - u - v, mid + u - v, mid + u + v, mid - u + v])
                labels.append(self.plane(kind, f"{name} {'-+'[int(sign > 0)]}{side}", n, mid, poly))
        top = centre + half[2] * axes[2]
        u, v = axes[0] * half[0], axes[1] * half[1]
        poly = np.array([top - u - v, top + u - v, top + u + v, top - u + v])
        return [*labels, HIDDEN, self.plane(kind, f"{name} top", axes[2], top, poly)]

    def scene(self) -> Scene:
        w = self.world
        g = [(w.planes[pid], lo, hi) for pid, lo, hi in self.ground]
        return Scene(
            plane_n=np.array([e["n"] for e, _, _ in g]),
            plane_d=np.array([e["d"] for e, _, _ in g]),
            plane_xlo=np.array([lo for _, lo, _ in g]),
            plane_xhi=np.array([hi for _, _, hi in g]),
            plane_labels=np.array([e["id"] for e, _, _ in g], dtype=np.int64),
            **primitive_arrays(self.boxes, self.cyls, self.ells),
        )


def primitive_arrays(boxes: list, cyls: list, ells: list) -> dict[str, Array]:
    """The box, cylinder and ellipsoid arrays of a :class:`~sigmaslam.datasets.raycast.Scene` from a
    builder's ``(centre, half sizes, yaw, 6 face labels)``, ``(centre xy, radius, z range, label)``
    and ``(centre, semi-axes, yaw, label)`` tuples (empty lists give empty arrays of the right width)."""
    return dict(
        box_center=np.array([b[0] for b in boxes]).reshape(-1, 3),
        box_half=np.array([b[1] for b in boxes]).reshape(-1, 3),
        box_yaw=np.array([b[2] for b in boxes]),
        box_labels=np.array([b[3] for b in boxes], dtype=np.int64).reshape(-1, 6),
        cyl_center=np.array([c[0] for c in cyls]).reshape(-1, 2),
        cyl_radius=np.array([c[1] for c in cyls]),
        cyl_z=np.array([c[2] for c in cyls]).reshape(-1, 2),
        cyl_labels=np.array([c[3] for c in cyls], dtype=np.int64),
        ell_center=np.array([e[0] for e in ells]).reshape(-1, 3),
        ell_axes=np.array([e[1] for e in ells]).reshape(-1, 3),
        ell_yaw=np.array([e[2] for e in ells]),
        ell_labels=np.array([e[3] for e in ells], dtype=np.int64),
    )


def road_centreline(samples: int = 4000) -> Array:
    """``(samples, 2)`` points along the road ring, counter-clockwise from its south side.

    The ring is :data:`ROAD`: a rectangle with rounded corners. Arc length starts at
    ``(x0 + 4, y0)``, heading east.
    """
    x0, y0, x1, y1, r = ROAD
    # straight pieces and quarter circles, in driving order
    pieces = [
        ("line", (x0 + r, y0), (x1 - r, y0)),
        ("arc", (x1 - r, y0 + r), -np.pi / 2),
        ("line", (x1, y0 + r), (x1, y1 - r)),
        ("arc", (x1 - r, y1 - r), 0.0),
        ("line", (x1 - r, y1), (x0 + r, y1)),
        ("arc", (x0 + r, y1 - r), np.pi / 2),
        ("line", (x0, y1 - r), (x0, y0 + r)),
        ("arc", (x0 + r, y0 + r), np.pi),
    ]
    lengths = [
        np.hypot(p[2][0] - p[1][0], p[2][1] - p[1][1]) if p[0] == "line" else r * np.pi / 2 for p in pieces
    ]
    total = float(np.sum(lengths))
    s = np.linspace(0.0, total, samples, endpoint=False)
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    out = np.empty((samples, 2))
    for k, p in enumerate(pieces):
        m = (s >= bounds[k]) & (s < bounds[k + 1])
        f = (s[m] - bounds[k]) / lengths[k]
        if p[0] == "line":
            a, b = np.array(p[1]), np.array(p[2])
            out[m] = a + f[:, None] * (b - a)
        else:
            ang = p[2] + f * np.pi / 2
            out[m] = np.array(p[1]) + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return out


def _footprints() -> tuple[Array, Array, Array]:
    """Centres ``(K, 2)``, half sizes ``(K, 2)`` and yaws ``(K,)`` of the buildings and walls."""
    rows = [(xr, yr, yaw) for _, xr, yr, _, yaw in BUILDINGS] + [(xr, yr, 0.0) for _, xr, yr, _ in WALLS]
    centres = np.array([[0.5 * (xr[0] + xr[1]), 0.5 * (yr[0] + yr[1])] for xr, yr, _ in rows])
    halves = np.array([[0.5 * (xr[1] - xr[0]), 0.5 * (yr[1] - yr[0])] for xr, yr, _ in rows])
    return centres, halves, np.deg2rad([yaw for _, _, yaw in rows])


_FOOTPRINTS = _footprints()


def _inside_buildings(xy: Array, margin: float) -> bool:
    """Whether ``xy`` lies within ``margin`` of a building's or wall's footprint."""
    centres, halves, yaw = _FOOTPRINTS
    d = xy - centres
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.abs(np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]))
    return bool(np.any(np.all(local <= halves + margin, axis=1)))


# clutter zones: kind, count, x range, y range
CLUTTER_ZONES = [
    ("tree", 7, (4.5, 7.5), (6.0, 27.0)),
    ("tree", 6, (8.0, 58.0), (25.5, 27.5)),
    ("tree", 4, (29.0, 35.0), (9.0, 23.0)),
    ("tree", 4, (64.0, 66.5), (3.0, 29.0)),
    ("tree", 3, (4.0, 60.0), (-1.5, -0.5)),
    ("car", 5, (10.0, 54.0), (6.3, 6.3)),
    ("car", 3, (23.0, 46.0), (33.2, 33.2)),
    ("car", 2, (58.6, 58.6), (8.0, 24.0)),
    ("person", 4, (29.0, 35.0), (8.0, 24.0)),
    ("person", 5, (3.0, 61.0), (-1.0, 33.5)),
    ("bush", 6, (4.0, 60.0), (4.0, 28.0)),
    ("lamp", 5, (6.0, 58.0), (0.3, 0.3)),
]
# per kind: clearance radius from the road centreline and buildings, spacing radius between objects
_FOOTPRINT = {
    "tree": (0.6, 2.0),
    "car": (1.0, 2.4),
    "person": (0.3, 0.4),
    "bush": (1.0, 1.1),
    "lamp": (0.2, 0.3),
}


def _clutter_parts(
    kind: str, x: float, y: float, g: float, rng: np.random.Generator, yaw: float
) -> list[dict]:
    if kind == "tree":
        trunk_h, r_trunk, r_crown = rng.uniform(2.2, 3.5), rng.uniform(0.15, 0.3), rng.uniform(1.3, 2.1)
        return [
            {"shape": "cylinder", "center": [x, y], "radius": r_trunk, "z": [g - 0.2, g + trunk_h + 0.5]},
            {
                "shape": "ellipsoid",
                "center": [x, y, g + trunk_h + 0.7 * r_crown],
                "axes": [r_crown, r_crown, r_crown * rng.uniform(0.9, 1.2)],
                "yaw": 0.0,
            },
        ]
    if kind == "car":
        c, s = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
        fwd, left = np.array([c, s]), np.array([-s, c])
        p = np.array([x, y])
        parts = [
            {"shape": "box", "center": [x, y, g + 0.62], "half": [1.85, 0.88, 0.28], "yaw": yaw},
            {
                "shape": "ellipsoid",
                "center": [x - 0.2 * c, y - 0.2 * s, g + 0.95],
                "axes": [1.35, 0.82, 0.55],
                "yaw": yaw,
            },
        ]
        for sign in (-1.0, 1.0):
            q = p + sign * 1.9 * fwd
            parts.append(
                {"shape": "ellipsoid", "center": [q[0], q[1], g + 0.6], "axes": [0.35, 0.86, 0.3], "yaw": yaw}
            )
            for side in (-1.0, 1.0):
                w = p + sign * 1.3 * fwd + side * 0.75 * left
                parts.append(
                    {
                        "shape": "ellipsoid",
                        "center": [w[0], w[1], g + 0.32],
                        "axes": [0.32, 0.12, 0.32],
                        "yaw": yaw,
                    }
                )
        return parts
    if kind == "person":
        h = rng.uniform(1.5, 1.7)
        return [
            {"shape": "cylinder", "center": [x, y], "radius": rng.uniform(0.17, 0.24), "z": [g - 0.1, g + h]},
            {"shape": "ellipsoid", "center": [x, y, g + h + 0.12], "axes": [0.11, 0.11, 0.13], "yaw": 0.0},
        ]
    if kind == "bush":
        a = rng.uniform(0.6, 1.0)
        return [
            {
                "shape": "ellipsoid",
                "center": [x, y, g + 0.3],
                "axes": [a, a * rng.uniform(0.7, 1.0), 0.7],
                "yaw": float(rng.uniform(0, 180)),
            }
        ]
    # lamp post
    return [
        {"shape": "cylinder", "center": [x, y], "radius": 0.07, "z": [g - 0.1, g + 4.8]},
        {"shape": "ellipsoid", "center": [x, y, g + 4.9], "axes": [0.3, 0.3, 0.15], "yaw": 0.0},
    ]


def build_world(seed: int = 0) -> CampusWorld:
    """Lay out the campus; ``seed`` only places the clutter (buildings and ground are fixed)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA4905]))
    world = CampusWorld(Scene(), ground_patches=_ground_patches())
    b = _Builder(world)
    gx0, gx1, gy0, gy1 = GROUND_BOUNDS
    for k, (lo, hi, _, _) in enumerate(world.ground_patches):
        xa, xb = max(lo, gx0), min(hi, gx1)
        corners = np.array([[xa, gy0], [xb, gy0], [xb, gy1], [xa, gy1]])
        xm = 0.5 * (xa + xb)
        poly = np.column_stack(
            [corners, world.ground_height(np.clip(corners[:, 0], xa + 1e-9, xb - 1e-9), corners[:, 1])]
        )
        n = world.ground_normal(np.array(xm))
        pid = b.plane(
            "ground", f"ground patch {k}", n, np.array([xm, 0.0, float(world.ground_height(xm, 0.0))]), poly
        )
        b.ground.append((pid, lo, hi))
    for name, xr, yr, h, yaw in BUILDINGS:
        cx, cy = 0.5 * (xr[0] + xr[1]), 0.5 * (yr[0] + yr[1])
        b.solid_box("facade", name, xr, yr, float(world.ground_height(cx, cy)) + h, yaw)
    for name, xr, yr, h in WALLS:
        cx, cy = 0.5 * (xr[0] + xr[1]), 0.5 * (yr[0] + yr[1])
        b.solid_box("wall", name, xr, yr, float(world.ground_height(cx, cy)) + h, 0.0)
    road = road_centreline(2000)
    placed: list[tuple[float, float, float]] = []
    for kind, count, xr, yr in CLUTTER_ZONES:
        r_road, r = _FOOTPRINT[kind]
        done = 0
        for _ in range(400 * count):
            if done == count:
                break
            x, y = rng.uniform(*xr), rng.uniform(*yr)
            p = np.array([x, y])
            if np.min(np.linalg.norm(road - p, axis=1)) < r_road + 1.2 or _inside_buildings(p, r_road + 0.3):
                continue
            if any(np.hypot(x - q[0], y - q[1]) < r + q[2] + 0.3 for q in placed):
                continue
            yaw = 90.0 if (kind == "car" and xr[0] == xr[1]) else 0.0
            if kind == "car":
                yaw += float(rng.normal(0.0, 3.0))
            parts = _clutter_parts(kind, x, y, float(world.ground_height(x, y)), rng, yaw)
            b.clutter(kind, parts)
            placed.append((x, y, r))
            done += 1
    world.scene = b.scene()
    _mark_coplanar(world.planes)
    return world


def _mark_coplanar(planes: list[dict]) -> None:
    """Give every plane a ``group``: the smallest id of the planes it coincides with."""
    nd = np.array([[*p["n"], p["d"]] for p in planes])
    for i, p in enumerate(planes):
        same = np.flatnonzero(np.all(np.abs(nd - nd[i]) < 1e-9, axis=1))
        p["group"] = int(same[0])
        p["coplanar_with"] = [int(j) for j in same if j != i]
