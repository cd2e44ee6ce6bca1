"""The IMU reader's one-pass checks and the parser's in-kernel table growth.

The fast path (:func:`fusion.io.i2nav._within`: one vectorised pass over the table) must
accept exactly what the exact per-problem checks accept, and the block parser, which now
stops when its table is full and resumes after growing it, must return the rows an
independent ``float()`` parse gives, with their line numbers.
"""
from __future__ import annotations

import numpy as np
import pytest

from fusion.errors import InputError
from fusion.io import i2nav
from fusion.io.textparse import parse_table

DT = 0.005
LINE = "{t:.6f} {gx:.12e} 2e-6 3e-6 1e-3 {az:.12e} -4.9e-2\n"


def _imu(tmp_path, n=50, odd=None, gx=1e-6, az=2e-3):
    rows = [LINE.format(t=100 + DT * k, gx=gx, az=az) for k in range(n)]
    for k, text in (odd or {}).items():
        rows[k] = text
    p = tmp_path / "imu.txt"
    p.write_text("".join(rows))
    return p


def test_parser_growth_inside_a_block_keeps_rows_and_lines(tmp_path):
    """5000 data rows between comment and blank lines in one block: the table fills at
    1024, 2048 and 4096 rows inside the kernel's pass; every value equals ``float(text)``
    (these fields are exact-path numbers) and every line number is the file's."""
    rng = np.random.default_rng(3)
    text, want, lines = [], [], []
    for k in range(5000):
        if k % 7 == 0:
            text.append("# comment\n" if k % 2 else "\n")
        row = [f"{x:.9e}" for x in rng.normal(size=3)]
        text.append(" ".join(row) + "\n")
        want.append([float(x) for x in row])
        lines.append(len(text))
    p = tmp_path / "t.txt"
    p.write_text("".join(text))
    tab = parse_table(p, 3)
    np.testing.assert_array_equal(tab.values, np.array(want))
    np.testing.assert_array_equal(tab.lines, lines)
    assert tab.bad_line == 0 and np.all(tab.ncols == 3)


def test_parser_bad_field_after_growth_names_its_line(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("1 2\n" * 3000 + "1 x\n")
    tab = parse_table(p, 2)
    assert len(tab) == 3000 and tab.bad_line == 3001 and tab.bad_field == 2


@pytest.mark.parametrize("factor, ok", [(0.999999, True), (1 - 1e-13, True), (1.000001, False)])
def test_rate_limit_fast_and_exact_paths_agree(tmp_path, factor, ok):
    """A gyro increment of ``factor`` times the limit MAX_RATE_DEG_S over 5 ms: 0.999999 is
    inside the fast path's bound, 1 - 1e-13 inside its 1e-12 margin (decided by the exact
    check), 1.000001 beyond the limit: an error at its line, field 2."""
    limit = i2nav.MAX_RATE_DEG_S * DT * np.pi / 180
    p = _imu(tmp_path, odd={17: LINE.format(t=100 + DT * 17, gx=factor * limit, az=2e-3)})
    if ok:
        assert i2nav.read_imu(p, 7, 200).dtheta[17, 0] == pytest.approx(factor * limit, rel=1e-12)
    else:
        with pytest.raises(InputError, match=r"imu.txt:18: angular rate .*field 2"):
            i2nav.read_imu(p, 7, 200)


def test_specific_force_limit_with_median_rate(tmp_path):
    """No rate given: the nominal interval is the median one (5 ms); 1e4 m/s^2 over it is
    50 m/s, so 50.00005 m/s in field 6 is an error and 49.99995 m/s is not."""
    bad = _imu(tmp_path, odd={30: LINE.format(t=100 + DT * 30, gx=1e-6, az=50.00005)})
    with pytest.raises(InputError, match=r"imu.txt:31: specific force .*field 6"):
        i2nav.read_imu(bad)
    good = _imu(tmp_path, odd={30: LINE.format(t=100 + DT * 30, gx=1e-6, az=49.99995)})
    assert len(i2nav.read_imu(good)) == 50


@pytest.mark.parametrize("first, second, line, words", [
    ("phys", "nan", 4, "angular rate"), ("nan", "phys", 4, "field 2 is not finite"),
    ("phys", "back", 4, "angular rate"), ("back", "phys", 4, "time goes backwards")])
def test_earliest_problem_wins_across_checks(tmp_path, first, second, line, words):
    """Line problems of every kind (non-finite, impossible sample, time going backwards)
    are collected together and the one on the earliest line is reported."""
    text = {"phys": lambda k: LINE.format(t=100 + DT * k, gx=1.0, az=2e-3),
            "nan": lambda k: LINE.format(t=100 + DT * k, gx=np.nan, az=2e-3),
            "back": lambda k: LINE.format(t=100 + DT * (k - 2), gx=1e-6, az=2e-3)}
    p = _imu(tmp_path, odd={3: text[first](3), 9: text[second](9)})
    with pytest.raises(InputError, match=f"imu.txt:{line}: .*{words}"):
        i2nav.read_imu(p, 7, 200)


def test_eight_columns_read_as_seven_or_eight(tmp_path):
    """The fast pass also covers the odometer column (finite, no bound) and a 7-column
    file parsed with room for 8 (columns=None)."""
    p = tmp_path / "imu8.txt"
    p.write_text("".join(LINE.format(t=100 + DT * k, gx=1e-6, az=2e-3)[:-1] + " 3.5\n" for k in range(20)))
    assert i2nav.read_imu(p).odometer.tolist() == [3.5] * 20
    p.write_text(p.read_text().replace(" 3.5\n", " inf\n", 1))
    with pytest.raises(InputError, match=r"imu8.txt:1: field 8 is not finite"):
        i2nav.read_imu(p, 8)
    assert i2nav.read_imu(_imu(tmp_path)).odometer is None
