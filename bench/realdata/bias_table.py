"""The before/after table of the turn-rate bias state from ``bias_ab.py`` rows:
``python bench/realdata/bias_table.py DIR PREFIX`` reads ``DIR/PREFIX-rN-{off,on}.json``."""

import json
import sys
from pathlib import Path

folder, prefix = Path(sys.argv[1]), sys.argv[2]
print("| robot | filter | bias state | ATE [m] | smoother ATE [m] | ratio to smoother | JCBB / known "
      "| NIS inside | NEES | divergence fired |")
print("|---|---|---|---|---|---|---|---|---|---|")
for robot in (1, 3, 4, 5):
    for key, name in (("rspkf", "RSPKF known"), ("ekf", "EKF known"), ("rspkf_jcbb", "RSPKF JCBB")):
        for mode in ("off", "on"):
            path = folder / f"{prefix}-r{robot}-{mode}.json"
            if not path.is_file():
                continue
            row = json.loads(path.read_text())
            r, sm = row[key], row["smoother"]
            if r is None:
                continue
            jk = f"{row['rspkf_jcbb']['ate'] / row['rspkf']['ate']:.2f}" if key == "rspkf_jcbb" else ""
            nis = "–" if r["nis_inside"] is None else f"{100 * r['nis_inside']:.1f}%"
            print(f"| {robot} | {name} | {'after' if mode == 'on' else 'before'} | {r['ate']:.3f} | "
                  f"{sm['ate']:.3f} | {r['ate'] / sm['ate']:.2f} | {jk} | {nis} | {r['nees']:.1f} | "
                  f"{'yes' if r['diverged'] else 'no'} |")
