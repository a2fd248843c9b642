"""Degenerate geometry in planar SLAM (issue 7 part 3): scans whose planes leave pose directions free.

Three synthetic situations, each for all four filters:

* (a) scans with no planes at all (a clutter-only ray-cast scan gives the extractor nothing): the
  filter runs on odometry, the vehicle covariance grows by exactly the motion model's propagation
  of ``Q`` and the scans are reported with translation and rotation rank 0;
* (b) a straight corridor (floor, ceiling, two parallel walls) driven along its axis: the
  along-corridor variance grows as in an odometry-only run while the across and vertical variances
  stay bounded, and every scan is reported with translation rank 2, free along x;
* (c) only the ground visible: x, y and yaw grow as with odometry alone, z, roll and pitch stay
  bounded, reported as translation rank 1 (free in x and y) and rotation rank 2 (free about z).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import replace

import numpy as np
import pytest

from pipeline_world import _feature, biased_odometry, sequence
from sigmaslam.cli.run import constraints_line
from sigmaslam.datasets.raycast import RayGrid, Scene, cast_rays
from sigmaslam.datasets.scan import Scan
from sigmaslam.features.extract import PlaneExtractor
from sigmaslam.geometry import state_to_pose
from sigmaslam.pipeline import NoiseSettings, PlanarSlam, SlamSettings, run_planar_slam, write_run
from sigmaslam.pipeline.constraints import plane_constraints, scan_ranges, underconstrained
from sigmaslam.pipeline.scans import ScanPlanes
from sigmaslam.slam.planes import SE3Motion, odometry_increment

FILTERS = ["ekf", "ukf", "ckf", "rspkf"]

#: noise of the degenerate-world runs: odometry noise large enough on every axis that the bound the
#: planes put on a constrained direction stands out within 40 scans; the synthetic ground is flat, so
#: level planes get the same normal floor as walls
NOISE = NoiseSettings(odometry_sigma=(0.03, 0.03, 0.03, 0.01, 0.01, 0.01),
                      level_normal_floor=NoiseSettings().normal_floor)


def _finite(result) -> bool:
    parts = [result.x_vehicle, result.P_vehicle, result.poses]
    parts += [a for plane, cov in result.landmarks.values() for a in (plane, cov)]
    return all(np.all(np.isfinite(a)) for a in parts)


def _no_planes(seq: list[ScanPlanes]) -> list[ScanPlanes]:
    return [dataclasses.replace(s, planes=[]) for s in seq]


def _straight_path(n: int, step: float = 1.0, yaw_rate: float = 0.0) -> np.ndarray:
    """Poses driving along +x at 1.5 m height (yaw turning by ``yaw_rate`` per scan)."""
    k = np.arange(n, dtype=float)
    yaw = yaw_rate * k
    x = np.concatenate([[0.0], np.cumsum(step * np.cos(yaw[:-1]))])
    y = np.concatenate([[0.0], np.cumsum(step * np.sin(yaw[:-1]))])
    return state_to_pose(np.stack([x, y, np.full(n, 1.5), np.zeros(n), np.zeros(n), yaw], axis=1))


def _rect(p, u, v, a, b):
    """Corners of the rectangle ``p + [−a, a]·u + [−b, b]·v``."""
    return np.array([p - a * u - b * v, p + a * u - b * v, p + a * u + b * v, p - a * u + b * v])


# --- the worlds -------------------------------------------------------------------------------
HALF_WIDTH, CEILING, VIEW = 2.0, 3.0, 12.0


def corridor_planes(T, rng):
    """Floor, ceiling and the two side walls of an endless corridor along x, within ``VIEW`` m."""
    p = T[:3, 3]
    ex, ey, ez = np.eye(3)
    out = []
    for plane, centre, u, v in [
        (np.array([0, 0, 1.0, 0.0]), [p[0], 0, 0], ex, ey),                         # floor
        (np.array([0, 0, -1.0, CEILING]), [p[0], 0, CEILING], ex, ey),              # ceiling
        (np.array([0, 1.0, 0, HALF_WIDTH]), [p[0], -HALF_WIDTH, CEILING / 2], ex, ez),   # right wall
        (np.array([0, -1.0, 0, HALF_WIDTH]), [p[0], HALF_WIDTH, CEILING / 2], ex, ez),   # left wall
    ]:
        b = HALF_WIDTH if plane[2] else CEILING / 2
        out.append(_feature(T, plane, _rect(np.array(centre, float), u, v, VIEW, b), rng, 0.003, 0.01, None))
    return out


def ground_planes(T, rng):
    """Only the ground ``z = 0`` within ``VIEW`` m."""
    p = T[:3, 3]
    ex, ey, _ = np.eye(3)
    return [_feature(T, np.array([0, 0, 1.0, 0.0]), _rect(np.array([p[0], p[1], 0.0]), ex, ey, VIEW, VIEW),
                     rng, 0.003, 0.01, None)]


def world_sequence(measure, n=40, seed=0, yaw_rate=0.0):
    rng = np.random.default_rng(seed)
    truth = _straight_path(n, yaw_rate=yaw_rate)
    odo = biased_odometry(truth, rng, scale=1.0, yaw_bias=0.0, sigma_t=0.02, sigma_r=0.003)
    return [ScanPlanes(k, float(k), odo[k], measure(truth[k], rng), 0.0) for k in range(n)], truth


@pytest.fixture(scope="module")
def corridor():
    return world_sequence(corridor_planes, 40, seed=1)


@pytest.fixture(scope="module")
def ground():
    return world_sequence(ground_planes, 40, seed=2, yaw_rate=0.02)


@pytest.fixture(scope="module")
def loop():
    return sequence(30, seed=4)


# --- the diagnostics themselves ---------------------------------------------------------------
def test_plane_constraints_ranks_and_free_directions():
    ex, ey, ez = np.eye(3)
    none = plane_constraints(5, np.zeros((0, 3)))
    assert (none.translation_rank, none.rotation_rank, none.n_used) == (0, 0, 0)
    assert len(none.unobserved_translation) == 3 and len(none.unobserved_rotation) == 3
    assert none.describe() == "translation in any direction; rotation about any axis"
    ground = plane_constraints(1, [ez, ez * 0.9999 + 0.01 * ex])
    assert ground.translation_rank == 1 and ground.rotation_rank == 2
    free = ground.unobserved_translation
    assert free.shape == (2, 3) and np.allclose(free @ ez, 0, atol=0.02)  # free in the ground plane
    assert abs(ground.unobserved_rotation[0] @ ez) > 0.999
    assert ground.describe() == "translation along x and y; rotation about z"
    hall = plane_constraints(2, [ez, -ez, ey, -ey])
    assert hall.translation_rank == 2 and hall.rotation_rank == 3
    assert np.allclose(hall.unobserved_translation, [ex]) and not hall.constrained
    assert hall.describe() == "translation along x"
    room = plane_constraints(3, [ez, ex, ey, -ex])
    assert room.constrained and room.describe() == "fully constrained"
    # two walls 3° apart do not pin the direction between them (below the 0.1 tolerance)
    a = np.deg2rad(3.0)
    vee = plane_constraints(4, [ez, ey, [np.sin(a), np.cos(a), 0.0]])
    assert vee.translation_rank == 2 and abs(vee.unobserved_translation[0] @ ex) > 0.99
    assert underconstrained([none, ground, hall, room]) == [5, 1, 2]
    assert scan_ranges([1, 2, 3, 7, 9, 10]) == "1-3, 7, 9-10"
    # the variance reduction of the update
    P0 = np.diag([4.0, 1, 1, 1, 1, 1])
    r = plane_constraints(0, [ez], P0, np.diag([4.0, 0.5, 1, 1, 1, 1]))
    assert np.allclose(r.variance_reduction, [0, 0.5, 0, 0, 0, 0])
    json.dumps(r.to_dict(), allow_nan=False)


# --- (a) no planes ----------------------------------------------------------------------------
def clutter_scan() -> Scan:
    """A ray-cast scan of posts and bushes only (no ground, no walls): most rays return nothing."""
    rng = np.random.default_rng(7)
    k = 60
    centres = rng.uniform(-10, 10, (k, 2))
    centres[np.linalg.norm(centres, axis=1) < 2] += 3.0
    scene = Scene(
        cyl_center=centres[:30], cyl_radius=rng.uniform(0.05, 0.2, 30), cyl_z=np.tile([-2.0, 2.0], (30, 1)),
        cyl_labels=np.arange(30),
        ell_center=np.column_stack([centres[30:], rng.uniform(-1, 1, k - 30)]),
        ell_axes=rng.uniform(0.3, 0.8, (k - 30, 3)), ell_yaw=rng.uniform(0, np.pi, k - 30),
        ell_labels=np.arange(30, k),
    )
    sweeps, elevations = 360, np.deg2rad(np.linspace(-30, 30, 32))
    az = 2 * np.pi * np.arange(sweeps) / sweeps
    A, E = np.meshgrid(az, elevations, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    t, _ = cast_rays(scene, np.zeros(3), dirs, 40.0, RayGrid(sweeps, elevations, np.eye(3)))
    valid = np.isfinite(t)
    pts = dirs[valid] * t[valid, None] + rng.normal(0, 0.01, (int(valid.sum()), 3))
    return Scan(0, pts, np.eye(4), grid_shape=(sweeps, len(elevations)), valid=valid)


def test_clutter_only_scan_has_no_planes():
    scan = clutter_scan()
    assert 1000 < len(scan.points) < 0.5 * scan.valid.size  # some returns, mostly empty rays
    assert PlaneExtractor().extract(scan) == []


def _propagated(motion, x_prev, P_prev, u, Q, h=1e-6):
    """First-order propagation ``F P Fᵀ + G Q Gᵀ`` of the SE(3) motion model (central differences)."""
    F, G = np.zeros((6, 6)), np.zeros((6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        F[:, j] = (motion(x_prev + e, u) - motion(x_prev - e, u)) / (2 * h)
        G[:, j] = (motion(x_prev, u + e) - motion(x_prev, u - e)) / (2 * h)
    return F @ P_prev @ F.T + G @ Q @ G.T


@pytest.mark.parametrize("name", FILTERS)
def test_scans_without_planes_run_on_odometry_and_are_reported(loop, name, tmp_path):
    seq, truth = loop
    gap = range(12, 18)
    seq = [dataclasses.replace(s, planes=[]) if s.index in gap else s for s in seq]
    r = run_planar_slam(seq, name, ground_truth=truth)
    assert _finite(r)
    c = {x.scan: x for x in r.constraints}
    assert underconstrained(r.constraints) == list(gap)
    settings = SlamSettings()
    motion = SE3Motion()
    for k in gap:
        assert (c[k].n_used, c[k].translation_rank, c[k].rotation_rank) == (0, 0, 0)
        assert np.all(c[k].variance_reduction == 0)
        u = odometry_increment(seq[k - 1].odometry_pose, seq[k].odometry_pose)
        Q = settings.noise.odometry_covariance(u)
        expected = _propagated(motion, r.x_vehicle[k - 1], r.P_vehicle[k - 1], u, Q)
        assert np.abs(r.P_vehicle[k] - expected).max() < 0.02 * np.abs(expected).max()
        # grows by the odometry noise: the position variance by at least Q's
        assert np.trace(r.P_vehicle[k][:3, :3] - r.P_vehicle[k - 1][:3, :3]) > 0.9 * np.trace(Q[:3, :3])
        assert np.allclose(r.x_vehicle[k][:3], motion(r.x_vehicle[k - 1], u)[:3], atol=1e-3)
    # the map is found again after the gap, and the run still beats odometry
    assert c[gap[-1] + 1].n_used >= 3 and c[gap[-1] + 1].constrained
    assert r.metrics["position_error"]["max"] < 0.5 * r.metrics["odometry_position_error"]["max"]
    assert constraints_line(r) == (f"{name}: 6 of 30 scans had too few plane constraints (scans 12-17); "
                                   "unobserved: 6× translation in any direction; rotation about any axis")
    out = write_run(r, tmp_path / "run", figures=False)
    run = json.loads((out / "run.json").read_text())
    assert run["summary"]["underconstrained_scans"] == list(gap)
    assert run["constraints_summary"]["translation_rank_counts"]["0"] == len(gap)
    assert [row["translation_rank"] for row in run["constraints"]][11:19] == [3, 0, 0, 0, 0, 0, 0, 3]
    states = np.load(out / "states.npz", allow_pickle=False)
    assert list(states["translation_rank"][12:18]) == [0] * 6


# --- (b) a corridor ---------------------------------------------------------------------------
def _with_and_without_planes(sequence, name, settings):
    """The run with the planes, and the vehicle variances of it and of the odometry-only run."""
    seq, truth = sequence
    r = run_planar_slam(seq, name, settings=settings, ground_truth=truth)
    odo = run_planar_slam(_no_planes(seq), name, settings=settings)
    assert _finite(r) and _finite(odo)
    return r, _variances(r), _variances(odo)


def _variances(r):
    return np.diagonal(r.P_vehicle, axis1=1, axis2=2)


def distance_variances(seq, name, settings, landmarks) -> np.ndarray:
    """Per scan, the variance of the vehicle's distance ``n_Wᵀp + d_W`` to each landmark in
    ``landmarks`` (from the joint vehicle-landmark covariance): the position relative to the map."""
    slam = PlanarSlam(replace(settings, filter=name), seq[0].odometry_pose)
    out = []
    for k, item in enumerate(seq):
        u = None if k == 0 else odometry_increment(seq[k - 1].odometry_pose, item.odometry_pose)
        slam.step(u, item.planes, item.index)
        x, P = slam.state.x, slam.state.P
        row = []
        for lid in landmarks:
            tangent = slam.state.landmark_tangent_slice(lid)
            idx = np.r_[0:3, np.arange(slam.state.tangent_dim)[tangent]]
            m = slam.state.landmark(lid)
            dm = x[:3]  # ∂(n_Wᵀp + d_W)/∂n_W on the vector plane ...
            if slam.engine.on_manifold:  # ... through n_W = Exp_n̂(B δ_ab) on S² × R
                dm = x[:3] @ slam.engine.landmark_manifold.basis(m)
            J = np.concatenate([m[:3], dm, [1.0]])
            row.append(J @ P[np.ix_(idx, idx)] @ J)
        out.append(row)
    return np.array(out)


@pytest.mark.parametrize("name", FILTERS)
def test_corridor_leaves_the_along_axis_free(corridor, name):
    seq, _ = corridor
    settings = SlamSettings(noise=NOISE)
    r, v, vo = _with_and_without_planes(corridor, name, settings)
    # along x the variance grows as with odometry alone: 40 steps of σ_x² = 0.03² each
    assert np.allclose(v[5:, 0], vo[5:, 0], rtol=0.05)
    growth = (v[-1, 0] - v[9, 0]) / 30
    assert growth == pytest.approx(NOISE.odometry_sigma[0] ** 2, rel=0.1)
    # across (y) and vertical (z): the distances to the four planes stay bounded (a few cm, flat) ...
    dist = distance_variances(seq, name, settings, landmarks=[0, 1, 2, 3])
    assert np.sqrt(dist).max() < 0.06 and dist[20:].max() < 1.2 * dist[20].max()
    # ... and in the world frame they grow only with the distance driven times the walls' direction
    # uncertainty (linearly), far below the odometry-only growth (∝ distance^1.5)
    for axis in (1, 2):
        assert v[-1, axis] < 0.1 * vo[-1, axis]
        assert np.sqrt(v[39, axis] / v[19, axis]) < 2.3 < np.sqrt(vo[39, axis] / vo[19, axis])
    assert np.all(v[-1, 3:] < 0.2 * vo[-1, 3:])  # all three angles are held by the walls and floor
    scans = [c for c in r.constraints if not c.anchor]
    assert all(c.translation_rank == 2 and c.rotation_rank == 3 for c in scans)
    assert all(abs(c.unobserved_translation[0][0]) > 0.99 for c in scans)  # the corridor's axis
    # the updates take (almost) nothing off the along-axis variance, and a clear share off the others
    assert all(c.variance_reduction[0] < 0.01 for c in scans)
    assert all(min(c.variance_reduction[1:3]) > 0.01 and min(c.variance_reduction[3:]) > 0.3 for c in scans)
    assert underconstrained(r.constraints) == list(range(1, 40))
    assert "39 of 40 scans" in constraints_line(r) and "39× translation along x" in constraints_line(r)
    assert len(r.landmarks) == 4  # floor, ceiling, two walls: re-found every scan, never duplicated


# --- (c) only the ground ----------------------------------------------------------------------
@pytest.mark.parametrize("name", FILTERS)
def test_ground_only_leaves_x_y_and_yaw_free(ground, name):
    seq, _ = ground
    settings = SlamSettings(noise=NOISE)
    r, v, vo = _with_and_without_planes(ground, name, settings)
    for axis in (0, 1, 5):  # x, y, yaw: as odometry alone
        assert np.allclose(v[5:, axis], vo[5:, axis], rtol=0.1), axis
    for axis in (3, 4):  # roll, pitch: bounded by the ground
        assert v[-1, axis] < 0.1 * vo[-1, axis], axis
        assert v[20:, axis].max() < 1.2 * v[20, axis], axis
    # the height above the ground stays bounded; the world z only grows with the distance driven times
    # the ground normal's uncertainty
    dist = distance_variances(seq, name, settings, landmarks=[0])
    assert np.sqrt(dist).max() < 0.06 and dist[20:].max() < 1.2 * dist[20].max()
    assert v[-1, 2] < 0.3 * vo[-1, 2]
    scans = [c for c in r.constraints if not c.anchor]
    assert all(c.translation_rank == 1 and c.rotation_rank == 2 for c in scans)
    assert all(np.allclose(c.unobserved_translation[:, 2], 0, atol=0.05) for c in scans)
    assert all(abs(c.unobserved_rotation[0][2]) > 0.99 for c in scans)
    line = constraints_line(r)
    assert "39 of 40 scans" in line and "39× translation along x and y; rotation about z" in line
    assert len(r.landmarks) == 1


# --- end to end: `sigmaslam run` on ray-cast corridor scans -----------------------------------
@pytest.fixture(scope="module")
def corridor_folder(tmp_path_factory):
    """Five uos scans driving 1 m apart along a long ray-cast corridor (no end wall in range)."""
    from features_scenes import Scene as RectScene
    from features_scenes import ray_directions, rect_from_corners, scan_scene
    from sigmaslam.datasets.uos import write_points, write_pose
    from sigmaslam.geometry import make_pose

    h, top, w = -1.0, 2.0, 1.5
    folder = tmp_path_factory.mktemp("corridor")
    rows, cols = 60, 180
    for k in range(5):
        x0, x1 = -40.0 - k, 40.0 - k  # the corridor in the sensor frame of scan k
        rects = [rect_from_corners([x0, -w, h], [x1, -w, h], [x0, w, h]),
                 rect_from_corners([x0, -w, top], [x1, -w, top], [x0, w, top]),
                 rect_from_corners([x0, -w, h], [x1, -w, h], [x0, -w, top]),
                 rect_from_corners([x0, w, h], [x1, w, h], [x0, w, top])]
        with np.errstate(invalid="ignore"):  # rays parallel to a rectangle
            sc = scan_scene(RectScene(rects, [], []), rows=rows, cols=cols, noise=0.01, max_range=20.0,
                            seed=k)
        full = ray_directions(rows, cols) * 32.767  # the no-return value keeps the grid
        full[sc.valid] = sc.points
        write_points(folder / f"scan{k:03d}.3d", full, decimals=3)
        write_pose(folder / f"scan{k:03d}.pose", make_pose(np.eye(3), [float(k), 0.0, 1.0]))
    return folder


def test_run_command_lists_the_underconstrained_scans(corridor_folder, tmp_path, capsys):
    from sigmaslam.cli.main import main

    out = tmp_path / "run"
    assert main(["run", str(corridor_folder), "--filter", "ekf", "--out", str(out), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert ("ekf: 4 of 5 scans had too few plane constraints (scans 1-4); unobserved: 4× translation "
            "along x") in printed
    run = json.loads((out / "run.json").read_text())
    assert run["summary"]["underconstrained_scans"] == [1, 2, 3, 4]
    assert [c["translation_rank"] for c in run["constraints"]] == [0, 2, 2, 2, 2]
    assert [c["rotation_rank"] for c in run["constraints"]] == [0, 3, 3, 3, 3]
    assert all(c["n_used"] >= 4 for c in run["constraints"][1:])  # (the extractor may split the ceiling)
