"""The association log of a planar run is spooled to disk: rows come back in order, memory stays flat."""

import tracemalloc

from sigmaslam.pipeline.run import DecisionLog


def test_rows_round_trip_in_order():
    log = DecisionLog([{"scan": 0, "kind": "new"}])
    log.extend({"scan": i, "kind": "match", "z": [0.1, 0.2, 0.3, 4.0]} for i in range(1, 5))
    assert len(log) == 5
    rows = list(log)
    assert [r["scan"] for r in rows] == [0, 1, 2, 3, 4] and rows[3]["z"][3] == 4.0
    log.append({"scan": 5})
    assert list(log)[-1] == {"scan": 5} and log[0]["kind"] == "new"


def test_memory_does_not_grow_with_the_log():
    log = DecisionLog()
    row = {"scan": 1, "kind": "match", "z": [0.1] * 4, "R": [[0.01] * 4] * 4, "centroid": [1.0, 2.0, 3.0]}
    tracemalloc.start()
    for _ in range(200):
        log.append(row)
    before, _ = tracemalloc.get_traced_memory()
    for _ in range(5000):
        log.append(row)
    after, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(log) == 5200
    assert after - before < 64 * 1024  # ~1.6 KB per row would be ~8 MB if kept in memory
