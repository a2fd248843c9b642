"""A/B of the turn-rate bias state on MRCLAM dataset 7: the runs of ``sigmaslam bench realdata``
(``run_robot``: RSPKF and EKF with known ids, RSPKF with JCBB, the robust smoother) with and without
it, one robot per call, the row saved as JSON (docs/benchmarks.md, "Odometry bias states").

Usage: ``python bench/realdata/bias_ab.py ROBOT {on,off} OUT.json [--quick] [--no-ekf]``
(``--no-ekf``: leave out the EKF run, to save CPU on full logs)."""

import json
import sys
from dataclasses import replace

from sigmaslam.benchmarks import realdata
from sigmaslam.datasets.mrclam import read_mrclam
from sigmaslam.pipeline.slam2d import run_slam2d

robot, mode, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
quick = "--quick" in sys.argv[4:]
folder = realdata.mrclam_folder()
settings, _ = realdata.calibrate(folder, bias=mode == "on")
seconds = realdata.QUICK_SECONDS if quick else None
if "--no-ekf" in sys.argv[4:]:
    log = realdata._prefix(read_mrclam(folder, robot), seconds)
    rs = run_slam2d(log, replace(settings, filter="rspkf", association="known"))
    row = {"robot": robot, "n_steps": int(rs.times.size), "rspkf": realdata._filter_row(log, rs), "ekf": None}
    jc = run_slam2d(log, replace(settings, filter="rspkf", association="jcbb"))
    row["rspkf_jcbb"] = realdata._filter_row(log, jc)
    row["smoother"] = realdata.smoother_ate(log, rs)
    if rs.bias.size:
        row["bias_final"] = [float(rs.bias[-1, 0]), float(rs.bias_sigma[-1, 0])]
else:
    row = realdata.run_robot(folder, robot, settings, seconds)
row["settings"] = settings.to_dict()
with open(out, "w") as f:
    json.dump(row, f, indent=1)
print(json.dumps({k: row[k] for k in ("robot", "rspkf", "ekf", "rspkf_jcbb", "smoother")}))
