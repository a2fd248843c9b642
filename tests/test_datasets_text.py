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


def test_fixed_width_fast_path_is_exact_and_falls_back_on_anything_else():
    from sigmaslam.datasets.text import parse_fixed_width

    rng = np.random.default_rng(7)
    parsed = 0
    for decimals in (1, 2, 3, 5):
        for scale in (1e-2, 1.0, 1e3, 1e6):
            v = rng.normal(size=(200, 3)) * scale
            v[::17] = 0.0
            text = format_fixed(v, decimals).decode()
            fast = parse_fixed_width(text)
            want = np.array([[float(t) for t in line.split()] for line in text.splitlines()])
            assert fast is not None
            np.testing.assert_array_equal(fast, want)
            assert np.array_equal(np.signbit(fast), np.signbit(want))
            parsed += 1
    assert parsed == 16
    zero = parse_fixed_width("  -0.0   1.5\n   0.0  -1.5\n")  # a negative zero, as float() reads it
    np.testing.assert_array_equal(zero, [[0.0, 1.5], [0.0, -1.5]])
    assert np.signbit(zero[0, 0]) and not np.signbit(zero[1, 0])
    for text in ("1.0 2.0\n1.0 2.0 \n",        # trailing space
                 "1.0 2.0\n1.0e1 2\n",         # exponent
                 "-.5 1.0\n-.5 1.0\n",         # no digit before the point
                 " 1.0  2.0\n -1.0 2.0\n",     # points in other columns
                 "1.0 2.0\n1.0-2.0\n",         # fields not separated
                 "--1.0\n -1.0\n", " -1.0\n- 1.0\n", "  1.0\n1 1.0\n",
                 "1.0\t2.0\n1.0\t2.0\n", "1.0 nan\n1.0 2.0\n", "1.0 2.0\n# c\n1.0 2.0\n",
                 "1234567890123456.0\n1234567890123456.0\n",  # more digits than a float holds exactly
                 "1.0 2.0\n1.0\n2.0\n", "1 2\n3 4\n", "1.0 2.0",
                 "1.0 2.0\n1.0 2.0x1.0 2.0\n",  # a byte other than the newline ending a line
                 "1.0 2.0\n1.0 2.0x"):
        assert parse_fixed_width(text) is None, text


def test_fixed_width_file_with_a_bad_line_still_names_it(tmp_path):
    v = np.arange(30, dtype=float).reshape(10, 3) / 3.0
    lines = format_fixed(v, 2).decode().splitlines()
    path = tmp_path / "scan000.3d"
    path.write_text("\n".join(lines) + "\n")
    np.testing.assert_array_equal(read_numeric_table(path, {3}), np.round(v, 2))
    bad = lines.copy()
    bad[6] = bad[6][:-4] + "x.00"  # same width, not a number
    path.write_text("\n".join(bad) + "\n")
    with pytest.raises(InputError, match=r"scan000\.3d:7: not a line of numbers"):
        read_numeric_table(path, {3})
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r":1: expected 4 numbers per line, found 3"):
        read_numeric_table(path, {4})
