"""A/B of the turn-rate bias state on MRCLAM dataset 7: the runs of ``sigmaslam bench realdata``
(``run_robot``: RSPKF and EKF with known ids, RSPKF with JCBB, the robust smoother) with and without
it, one robot per call, the row saved as JSON (docs/benchmarks.md, "Odometry bias states").

Usage: ``python bench/realdata/bias_ab.py ROBOT {on,off} OUT.json [--quick] [--no-ekf]``
(``--no-ekf``: leave out the EKF run, to save CPU on full logs)."""

import json
import sys

from sigmaslam.benchmarks import realdata

robot, mode, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
quick = "--quick" in sys.argv[4:]
folder = realdata.mrclam_folder()
settings, _ = realdata.calibrate(folder, bias=mode == "on")
seconds = realdata.QUICK_SECONDS if quick else None
row = realdata.run_robot(folder, robot, settings, seconds, ekf="--no-ekf" not in sys.argv[4:])
row["settings"] = settings.to_dict()
with open(out, "w") as f:
    json.dump(row, f, indent=1)
print(json.dumps({k: row[k] for k in ("robot", "rspkf", "ekf", "rspkf_jcbb", "smoother")}))
