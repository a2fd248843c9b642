"""The NIS divergence check on the long simulated run: the paper's route driven ``--loops`` times.

``sigmaslam sim2d`` summarizes errors and NEES but does not run the NIS check of
``sigmaslam.eval.consistency.nis_consistency`` (the check ``slam2d`` and ``run`` report). This
script drives the same chunk code (``sim.runs``: the simulator's controls and measurements through
the SLAM step, known ids, all runs batched) and applies the check to every run's NIS sequence
(NIS and dof summed over each observation step's updates).

Usage: ``python bench/realdata/long_nis.py [LOOPS] [RUNS] [FILTERS]`` (defaults 5, 10, ekf,rspkf).
Prints, per filter: steps, observation steps, runs, how many runs the check flagged, the share of
observation steps whose NIS is above its 95 % χ² quantile (5 % when consistent), and the vehicle
NEES time average (3 when consistent).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from sigmaslam.eval.consistency import nis_consistency
from sigmaslam.filter import CovarianceHealth
from sigmaslam.sim.chunks import ChunkTask
from sigmaslam.sim.config import SimSettings
from sigmaslam.sim.maps import default_map
from sigmaslam.sim.runs import _drive, _engine, _errors
from sigmaslam.sim.simulator import simulate_path
from sigmaslam.slam.association import KnownIds
from sigmaslam.slam.observations import LandmarkKeys
from sigmaslam.slam.state import SlamState
from sigmaslam.slam.step import SlamStep


def check(filter_name: str, loops: int, runs: int, seed: int = 0) -> dict:
    """Run ``runs`` batched Monte Carlo runs of ``filter_name`` on the route driven ``loops`` times."""
    cfg = SimSettings().replace(loops=loops, max_steps=10**7)
    sim_map = default_map()
    path = simulate_path(sim_map, cfg)
    task = ChunkTask(filter_name, list(range(runs)), seed, cfg, sim_map, path)
    health = CovarianceHealth()
    keys = LandmarkKeys()
    step = SlamStep(_engine(task, health, 0), KnownIds(keys), keys)
    state = SlamState.initial(np.tile(sim_map.start, (runs, 1)), np.tile(np.eye(3) * cfg.initial_sigma**2,
                                                                          (runs, 1, 1)))
    nis, dof = [], []

    def record(true_ids, outcome) -> None:
        # batched records: each r.nis is (runs,); the step's NIS is their sum, per run
        total = np.zeros(runs)
        for r in outcome.records:
            total += np.asarray(r.nis, dtype=float)
        nis.append(total if outcome.records else np.full(runs, np.nan))
        dof.append(int(outcome.nis_dof))

    t0 = time.process_time()
    est, Pvv = _drive(step, state, task, task.runs, on_outcome=record)
    cpu = time.process_time() - t0
    _, _, ne = _errors(est, Pvv, path.poses)
    nis_a, dof_a = np.array(nis).T, np.array(dof)  # (runs, steps), (steps,)
    reports = [nis_consistency(nis_a[i], dof_a) for i in range(runs)]
    return {"filter": filter_name, "steps": path.n_steps, "completed": path.completed,
            "observation_steps": len(dof), "runs": runs,
            "flagged": sum(bool(r.diverged.any()) for r in reports),
            "outside": float(np.mean([r.outside[r.dof > 0].mean() for r in reports])),
            "nees": float(np.nanmean(ne)), "cpu_s": cpu, "repairs": health.repairs}


def main(argv: list[str]) -> None:
    loops = int(argv[0]) if argv else 5
    runs = int(argv[1]) if len(argv) > 1 else 10
    filters = argv[2].split(",") if len(argv) > 2 else ["ekf", "rspkf"]
    print("| filter | loops | steps | observation steps | runs | runs flagged by the NIS check | "
          "NIS above 95 % | NEES (3 dof) | CPU [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for f in filters:
        r = check(f, loops, runs)
        print(f"| {f} | {loops} | {r['steps']}{'' if r['completed'] else ' (incomplete)'} | "
              f"{r['observation_steps']} | {r['runs']} | {r['flagged']} | {100 * r['outside']:.1f} % | "
              f"{r['nees']:.2f} | {r['cpu_s']:.0f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
