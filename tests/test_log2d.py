"""The 2D log format: parsing, errors with line numbers, round trip."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.datasets.log2d import Log2D, read_log2d, write_log2d
from sigmaslam.errors import InputError

GOOD = """\
# a tiny log
NOISE control 0.1 0.02
NOISE observation 0.5 0.01   # trailing comment
LANDMARK a 5 5
LANDMARK 7 -3 2.5
TRUTH 0 0 0 0
ODOM_VW 0 1.0 0.1
OBS 0.5 7.0 0.78 a
OBS 0.5 4.0 2.0
odom_vw 1.0 1.0 0.0
TRUTH 1.0 1 0.05 0.1
"""


def test_parse_good_log(tmp_path):
    p = tmp_path / "good.log"
    p.write_text(GOOD)
    log = read_log2d(p)
    assert log.odometry_kind == "vw"
    np.testing.assert_allclose(log.odometry_t, [0.0, 1.0])
    np.testing.assert_allclose(log.odometry_u, [[1.0, 0.1], [1.0, 0.0]])
    np.testing.assert_allclose(log.observation_z, [[7.0, 0.78], [4.0, 2.0]])
    assert log.observation_id == ["a", None]
    assert not log.all_ids_known
    assert log.has_truth and log.truth_pose.shape == (2, 3)
    assert set(log.landmarks) == {"a", "7"}
    np.testing.assert_allclose(log.landmarks["7"], [-3.0, 2.5])
    assert log.noise == {"control": (0.1, 0.02), "observation": (0.5, 0.01)}


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("ODOM_VW 0 1\n", 1, "needs 3 numbers"),
        ("ODOM_VW 0 1 0\nODOM_DELTA 1 0 0 0\n", 2, "one odometry type"),
        ("# c\nOBS 0 -1 0\n", 2, "range must be >= 0"),
        ("OBS 0 1 0\nOBS 0 1 x\n", 2, "expected numbers"),
        ("OBS 1 1 0\nOBS 0.5 1 0\n", 2, "goes back"),
        ("LANDMARK a 1 2\nLANDMARK a 3 4\n", 2, "given twice"),
        ("FOO 1 2\n", 1, "unknown record type"),
        ("NOISE wind 1\n", 1, "unknown NOISE name"),
        ("NOISE observation 1\n", 1, "needs 2 values"),
        ("NOISE initial 1 -1 0\n", 1, ">= 0"),
        ("TRUTH 0 1 nan 0\n", 1, "finite"),
        ("OBS 0 1 0 a b\n", 1, "OBS needs"),
    ],
)
def test_bad_lines_point_at_the_line(tmp_path, text, line, fragment):
    p = tmp_path / "bad.log"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        read_log2d(p)
    assert exc.value.line == line
    assert fragment in str(exc.value)
    assert str(exc.value).startswith(f"{p}:{line}: ")


def test_control_noise_size_must_match_odometry(tmp_path):
    p = tmp_path / "n.log"
    p.write_text("NOISE control 0.1 0.1\nODOM_DELTA 0 1 0 0\n")
    with pytest.raises(InputError, match="3 components"):
        read_log2d(p)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_log2d(tmp_path / "nope.log")


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    log = Log2D(
        odometry_kind="delta",
        odometry_t=np.arange(5.0),
        odometry_u=rng.normal(size=(5, 3)),
        observation_t=np.array([1.0, 1.0, 3.0]),
        observation_z=np.abs(rng.normal(size=(3, 2))),
        observation_id=["1", "2", "1"],
        truth_t=np.arange(5.0),
        truth_pose=rng.normal(size=(5, 3)),
        landmarks={"1": np.array([1.0, 2.0]), "2": np.array([-1.0, 0.5])},
        noise={"control": (0.1, 0.1, 0.01), "observation": (0.2, 0.02)},
    )
    p = tmp_path / "rt.log"
    write_log2d(p, log, header="generated\nby a test")
    back = read_log2d(p)
    assert p.read_text().startswith("# generated\n# by a test\n")
    assert back.odometry_kind == "delta"
    for name in ("odometry_t", "odometry_u", "observation_t", "observation_z", "truth_t", "truth_pose"):
        np.testing.assert_allclose(getattr(back, name), getattr(log, name), rtol=1e-9, atol=1e-12)
    assert back.observation_id == log.observation_id and back.all_ids_known
    assert back.noise.keys() == log.noise.keys()
    np.testing.assert_allclose(back.noise["control"], log.noise["control"])
    np.testing.assert_allclose(back.landmarks["2"], [-1.0, 0.5])
