"""Numeric text I/O: the fast fixed-point formatter and the table reader's fast and slow paths."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.datasets.text import format_fixed, read_numeric_table
from sigmaslam.errors import InputError


def test_format_fixed_layout():
    v = np.array([[0.0, -0.04, 3276.7], [-1234.56, 12.35, -0.06], [5.0, -3276.7, 0.95]])
    lines = format_fixed(v, 1).decode().splitlines()
    # rounded after scaling (12.35 * 10 = 123.5 → 124, half to even); -0.04 prints without a sign
    assert [line.split() for line in lines] == [["0.0", "0.0", "3276.7"], ["-1234.6", "12.4", "-0.1"],
                                                ["5.0", "-3276.7", "1.0"]]
    assert len({len(line) for line in lines}) == 1  # fixed width
    assert format_fixed(np.array([[7.0, -3.0]]), 0) == b" 7 -3\n"


@pytest.mark.parametrize("decimals", [0, 1, 3])
def test_format_fixed_values_parse_back(decimals):
    rng = np.random.default_rng(decimals)
    v = np.concatenate([rng.normal(0, 1000, (3000, 3)), rng.normal(0, 0.01, (100, 3)), np.zeros((1, 3))])
    back = np.array(format_fixed(v, decimals).split(), dtype=float).reshape(v.shape)
    assert np.abs(back - v).max() <= 0.5 * 10.0**-decimals + 1e-9
    zero = "0" if decimals == 0 else "0." + "0" * decimals
    assert "-" + zero not in format_fixed(v, decimals).decode().split()  # no negative zero


def test_read_table_fast_and_slow_paths(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("")
    assert read_numeric_table(f, {3}).shape == (0, 3)
    f.write_text("header line\n1 2 3\n4 5 6\n")
    np.testing.assert_array_equal(read_numeric_table(f, {3}), [[1, 2, 3], [4, 5, 6]])
    with pytest.raises(InputError) as err:
        read_numeric_table(f, {3}, header=False)
    assert err.value.line == 1
    f.write_text("1 2 3\n4 5 6\nend\n")
    with pytest.raises(InputError, match="not a line of numbers") as err:
        read_numeric_table(f, {3})
    assert err.value.line == 3
    f.write_text("1 2\n3 4\n")
    with pytest.raises(InputError, match="expected 3 numbers per line, found 2") as err:
        read_numeric_table(f, {3})
    assert err.value.line == 1
    with pytest.raises(InputError, match="cannot read"):
        read_numeric_table(tmp_path / "missing.txt")
