"""Does a change to the plane extractor keep its results? Extract, pickle, compare.

    PYTHONPATH=OLD/src python bench/extraction_identity.py dump old.pkl DATASET...
    PYTHONPATH=NEW/src python bench/extraction_identity.py dump new.pkl DATASET...
    python bench/extraction_identity.py compare old.pkl new.pkl

``dump`` extracts every 10th scan of each dataset (every scan of one with at most 20) with the
default :class:`~sigmaslam.features.extract.PlaneExtractor` of the sigmaslam on ``PYTHONPATH`` and
pickles every feature's fields and each scan's CPU seconds; ``compare`` reports the fields that
differ (bit for bit) and the largest difference of each.
"""

from __future__ import annotations

import pickle
import sys
import time

import numpy as np


def dump(out: str, paths: list[str]) -> None:
    from sigmaslam.datasets.registry import open_dataset
    from sigmaslam.features.extract import PlaneExtractor

    extract = PlaneExtractor().extract
    features, cpu = {}, {}
    for path in paths:
        ds = open_dataset(path)
        for i in range(0, len(ds), 10 if len(ds) > 20 else 1):
            scan = ds.load(i)
            t = time.process_time()
            planes = extract(scan)
            cpu[(path, i)] = time.process_time() - t
            features[(path, i)] = [dict(vars(f)) for f in planes]
    with open(out, "wb") as f:
        pickle.dump({"features": features, "cpu": cpu}, f)
    print(f"{out}: {sum(len(v) for v in features.values())} planes of {len(features)} scans, "
          f"{sum(cpu.values()):.2f} s CPU")


def compare(a_file: str, b_file: str) -> int:
    with open(a_file, "rb") as f:
        a = pickle.load(f)["features"]
    with open(b_file, "rb") as f:
        b = pickle.load(f)["features"]
    if a.keys() != b.keys():
        print("the two files hold different scans")
        return 1
    compared, differ, worst = 0, [], {}
    for key in a:
        if len(a[key]) != len(b[key]):
            differ.append((key, "number of planes"))
            continue
        for m, (x, y) in enumerate(zip(a[key], b[key])):
            compared += 1
            for name in x:
                u, v = np.asarray(x[name]), np.asarray(y[name])
                if u.shape != v.shape:
                    differ.append((key, m, name, "shape"))
                elif not np.array_equal(u, v, equal_nan=True):
                    differ.append((key, m, name))
                    worst[name] = max(worst.get(name, 0.0), float(np.max(np.abs(u - v))) if u.size else 0.0)
    print(f"{compared} planes compared; {len(differ)} fields differ; largest difference per field: {worst}")
    for d in differ[:20]:
        print("  ", d)
    return 0 if not differ else 1


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "dump":
        dump(sys.argv[2], sys.argv[3:])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
