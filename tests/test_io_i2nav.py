"""i2Nav text formats: fast parser/formatter accuracy, round trips, validation errors,
atomic writes, and the head of the synthetic drive files."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fusion.errors import InputError
from fusion.io import textparse as tp
from fusion.io import i2nav
from fusion.types import GnssData, ImuData, Trajectory

DATA = Path(__file__).parent / "data" / "io"
RNG = np.random.default_rng(20240601)


def ulps(a, b):
    """Distance in units in the last place between float arrays of equal sign."""
    ia = np.asarray(a, np.float64).view(np.int64)
    ib = np.asarray(b, np.float64).view(np.int64)
    return np.abs(ia - ib)


def write_text(path, text):
    Path(path).write_text(text)
    return path


# --- parser and formatter ----------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["%.12e", "%.6f", "%.10f", "%.17g", "%.3e", "%.20e", "%.25f"])
def test_parser_agrees_with_float(tmp_path, fmt):
    mag = 10.0 ** RNG.uniform(-30, 15, 3000)
    x = RNG.choice([-1.0, 1.0], 3000) * mag * RNG.uniform(1, 10, 3000)
    texts = [fmt % v for v in x]
    path = write_text(tmp_path / "x.txt", "\n".join(" ".join(texts[i:i + 3]) for i in range(0, 3000, 3)))
    tab = tp.parse_table(path, 3)
    assert tab.bad_line == 0 and len(tab) == 1000
    want = np.array([float(s) for s in texts]).reshape(-1, 3)
    assert np.all(ulps(tab.values, want) <= 2)
    if fmt in ("%.12e", "%.6f", "%.10f"):     # the fast path: correctly rounded
        assert np.mean(ulps(tab.values, want) == 0) > 0.999


def test_parser_full_exponent_range(tmp_path):
    x = 10.0 ** RNG.uniform(-307, 308, 3000) * RNG.choice([-1.0, 1.0], 3000)
    texts = [f"%.{RNG.integers(1, 20)}e" % v for v in x]
    tab = tp.parse_table(write_text(tmp_path / "x.txt", "\n".join(texts)), 1)
    assert np.all(ulps(tab.values[:, 0], [float(t) for t in texts]) <= 2)


def test_parser_special_fields(tmp_path):
    path = write_text(tmp_path / "x.txt", "\ufeff1 +2.5 -.5\t5.,1E3\r\n"
                                          "nan -inf Infinity # trailing\n"
                                          "0.000000000000000000000012345678901234567890 1e-320 -0\n"
                                          "1.5e305 1.7976931348623157e308 123456789012345678901234567890\n")
    tab = tp.parse_table(path, 5)
    assert list(tab.ncols) == [5, 3, 3, 3]
    assert np.all(ulps(tab.values[3, :3], [1.5e305, 1.7976931348623157e308, 1.2345678901234568e29]) <= 1)
    np.testing.assert_array_equal(tab.values[0], [1, 2.5, -0.5, 5, 1000])
    assert np.isnan(tab.values[1, 0]) and tab.values[1, 1] == -np.inf and tab.values[1, 2] == np.inf
    assert ulps(tab.values[2, 0], 1.2345678901234567890e-23) <= 2
    assert tab.values[2, 1] == 1e-320 and np.signbit(tab.values[2, 2])


@pytest.mark.parametrize("bad", ["1.2.3", "12a", "e5", "-", "1e", "0x10", "--1"])
def test_parser_rejects(tmp_path, bad):
    tab = tp.parse_table(write_text(tmp_path / "x.txt", f"1 2\n3 {bad} 4\n"), 3)
    assert (tab.bad_line, tab.bad_field, len(tab)) == (2, 2, 1)


def test_formatter_matches_printf():
    """Every kind of field on the numba fast path, byte for byte like printf (ties to even)."""
    n = 4000
    fmt = "%d %.6f %.11f %.2f %.8f %.12e %.3e"
    top = [1e9, 1e9, 1e4, 1e12, 1e7, 1e30, 1e30]       # |x| * 10^decimals stays below 4e15 for %f
    special = [0.125, 0.375, 2.5, 0.625, -0.0, 0.0, -1e-7, 1e-7, 5e-7, -5e-7, 0.5, 1.5, 9.9999995,
               99.9999999999, 999.9999995, -999.99999999, 123.0, 0.1, 0.2, 0.3, 1.0000005, 359.999999996,
               -1.0, 3.0, 7.0, 1 / 3, 2 / 3, 0.005, 0.015, 1.005]
    cols = []
    for c, hi in enumerate(top):
        x = RNG.choice([-1.0, 1.0], n) * 10.0 ** RNG.uniform(-12, np.log10(hi), n)
        x[:len(special)] = special
        cols.append(np.trunc(x) if c == 0 else x)
    cols = np.array(cols)
    cols[5:, -3:] = [[1e-270, 9.9999999999995e99, -4.2e-250], [1e-270, 9.9995e99, 5e-200]]
    want = "".join(fmt % tuple(row) + "\n" for row in cols.T.tolist()).encode()
    kinds, precs, _ = tp._parse_fmt(fmt, 7)
    out = np.empty(200 * n, np.uint8)
    m, done = tp._format_rows(cols, 0, n, kinds, precs, tp.POW10_HI, tp.POW10_LO, tp._W_NAN, tp._W_INF, out)
    assert done == n
    assert out[:m].tobytes() == want
    assert tp.format_table(cols.T, fmt) == want


def test_formatter_exponent_rounding_with_inexact_powers():
    """%.12e of values whose scaling power of ten is not a double (needs the double-double)."""
    n = 100_000
    x = 10.0 ** np.concatenate([RNG.uniform(-20, -11, n // 2), RNG.uniform(13, 30, n // 2)])
    # exact ties of 13 significant digits: large integers ending in 5 (half-even decides)
    x[:6] = [4.9196156798515e16, 2.0500557271315e16, 2.1730810484255e16, 4.0918575875495e16,
             1.0000000000005e15, 1.2345678901235e14]
    want = "".join("%.12e\n" % v for v in x.tolist()).encode()
    assert tp.format_table(x[:, None], "%.12e") == want


def test_formatter_special_values():
    data = np.array([[np.nan, np.inf, -np.inf, 1e20, 1e300], [1.0, -1.0, 0.0, 2.0, 3.0],
                     [1.0, -1.0, 0.0, -1e25, 1e-300], [0.5, 1.5, 2.5, 3.5, 4.5], [1e-320, 0, 0, 0, 5e-324]])
    fmt = "%.6f %.3f %.12e %.6f %.6e"
    want = "".join(fmt % tuple(r) + "\n" for r in data.tolist()).encode()
    assert tp.format_table(data, fmt) == want
    assert tp.format_table(np.array([[1e20], [1.0]]), "%d") == b"100000000000000000000\n1\n"


# --- round trips --------------------------------------------------------------------------
def random_imu(n=500, odometer=False):
    t = 456300.0 + 0.005 * np.arange(1, n + 1)
    return ImuData(t, RNG.normal(0, 1e-5, (n, 3)), RNG.normal(0, 5e-2, (n, 3)),
                   RNG.uniform(0, 30, n) if odometer else None, t[0] - 0.005)


@pytest.mark.parametrize("odometer", [False, True])
def test_imu_round_trip(tmp_path, odometer):
    imu = random_imu(odometer=odometer)
    i2nav.write_imu(tmp_path / "imu.txt", imu)
    back = i2nav.read_imu(tmp_path / "imu.txt", 8 if odometer else 7, 200)
    np.testing.assert_allclose(back.t, imu.t, rtol=0, atol=5e-7)
    np.testing.assert_allclose(back.dtheta, imu.dtheta, rtol=5e-13)
    np.testing.assert_allclose(back.dvel, imu.dvel, rtol=5e-13)
    assert back.t0 == pytest.approx(imu.t[0] - 0.005, abs=1e-9)
    if odometer:
        np.testing.assert_allclose(back.odometer, imu.odometer, atol=5e-7)
    else:
        assert back.odometer is None
    assert back.dtheta.flags.c_contiguous and back.dvel.flags.c_contiguous


@pytest.mark.parametrize("with_vel", [False, True])
def test_gnss_round_trip(tmp_path, with_vel):
    m = 50
    g = GnssData(456300.0 + np.arange(m), np.radians(30.44 + RNG.normal(0, 1e-3, m)),
                 np.radians(114.47 + RNG.normal(0, 1e-3, m)), 20 + RNG.normal(0, 1, m),
                 RNG.uniform(0.005, 0.05, (m, 3)),
                 RNG.normal(0, 10, (m, 3)) if with_vel else None,
                 RNG.uniform(0.01, 0.1, (m, 3)) if with_vel else None)
    i2nav.write_gnss(tmp_path / "gnss.txt", g)
    ncol = len(open(tmp_path / "gnss.txt").readline().split())
    assert ncol == (13 if with_vel else 7)
    back = i2nav.read_gnss(tmp_path / "gnss.txt")
    np.testing.assert_allclose(back.t, g.t, atol=5e-7)
    np.testing.assert_allclose(back.lat, g.lat, rtol=0, atol=np.radians(5e-12))
    np.testing.assert_allclose(back.lon, g.lon, rtol=0, atol=np.radians(5e-12))
    np.testing.assert_allclose(back.h, g.h, atol=5e-6)
    np.testing.assert_allclose(back.pos_std, g.pos_std, atol=5e-7)
    if with_vel:
        np.testing.assert_allclose(back.vel_n, g.vel_n, atol=5e-7)
        np.testing.assert_allclose(back.vel_std, g.vel_std, atol=5e-7)
    else:
        assert back.vel_n is None and back.vel_std is None


def test_gnss_tiny_std_survives(tmp_path):
    g = GnssData(np.array([1.0, 2.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.full((2, 3), 1e-7))
    i2nav.write_gnss(tmp_path / "g.txt", g)
    np.testing.assert_allclose(i2nav.read_gnss(tmp_path / "g.txt").pos_std, 1e-7, rtol=1e-6)


def test_nav_round_trip_with_week_rollover_and_yaw(tmp_path):
    n = 300
    t = 604800.0 - 1.0 + 0.01 * np.arange(n)          # crosses the end of the week
    euler = np.column_stack([RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-1.5, 1.5, n),
                             RNG.uniform(-np.pi, np.pi, n)])
    euler[0, 2] = -1e-12                                  # just below north: written 0.00000000
    traj = Trajectory(t, np.radians(30 + RNG.normal(0, 0.01, n)), np.radians(114 + RNG.normal(0, 0.01, n)),
                      RNG.normal(50, 10, n), RNG.normal(0, 20, (n, 3)), euler, week=2200)
    i2nav.write_nav(tmp_path / "x.nav", traj)
    rows = np.loadtxt(tmp_path / "x.nav")
    assert rows.shape == (n, 11)
    assert set(rows[:, 0]) == {2200, 2201} and rows[:, 1].max() < 604800
    assert np.all((rows[:, 10] >= 0) & (rows[:, 10] < 360)) and rows[0, 10] == 0.0
    back = i2nav.read_nav(tmp_path / "x.nav")
    assert back.week == 2200
    np.testing.assert_allclose(back.t, t, atol=5e-7)
    np.testing.assert_allclose(back.lat, traj.lat, atol=np.radians(5e-12), rtol=0)
    np.testing.assert_allclose(back.lon, traj.lon, atol=np.radians(5e-12), rtol=0)
    np.testing.assert_allclose(back.h, traj.h, atol=5e-6)
    np.testing.assert_allclose(back.vel_n, traj.vel_n, atol=5e-7)
    dyaw = np.angle(np.exp(1j * (back.euler - euler)))
    assert np.max(np.abs(dyaw)) < np.radians(5e-9)
    assert np.all(np.abs(back.euler[:, 2]) <= np.pi)


def test_nav_format_is_kfgins_like(tmp_path):
    traj = Trajectory(np.array([456300.005]), np.radians([30.4447873701]), np.radians([114.4718632047]),
                      np.array([20.899]), np.array([[0.1, -0.0000001, 2.0]]), np.radians([[1.0, -2.0, -90.0]]),
                      week=2200)
    i2nav.write_nav(tmp_path / "x.nav", traj)
    assert (tmp_path / "x.nav").read_text() == ("2200 456300.005000 30.44478737010 114.47186320470 20.89900 "
                                                "0.100000 -0.000000 2.000000 1.00000000 -2.00000000 270.00000000\n")


# --- validation ---------------------------------------------------------------------------
IMU_LINE = "{t:.6f} 1e-6 2e-6 3e-6 1e-3 2e-3 -4.9e-2\n"


def imu_text(times, odd=None):
    lines = [IMU_LINE.format(t=t) for t in times]
    if odd:
        for k, v in odd.items():
            lines[k] = v
    return "".join(lines)


def expect_error(func, path, line, *words):
    with pytest.raises(InputError) as e:
        func(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}:{line}: " if line else f"{path}: "), msg
    assert e.value.line == line
    for w in words:
        assert w in msg, msg
    return msg


T = 100.0 + 0.005 * np.arange(10)


@pytest.mark.parametrize("odd, line, words", [
    ({3: "100.015 1 2 3 4 5\n"}, 4, ["expected 7 columns like line 1, got 6"]),
    ({0: "100.0 1 2 3 4 5 6 7 8\n"}, 1, ["expected 7 or 8 columns", "got 9"]),
    ({5: "100.025 1e-6 2e-6 x3 1e-3 2e-3 1\n"}, 6, ["field 4 is not a number", "'x3'"]),
    ({4: "100.020 1e-6 nan 3e-6 1e-3 2e-3 1\n"}, 5, ["field 3 is not finite", "nan"]),
    ({7: "100.035 1e-6 2e-6 3e-6 inf 2e-3 1\n"}, 8, ["field 5 is not finite", "inf"]),
    ({6: IMU_LINE.format(t=100.02)}, 7, ["time goes backwards", "100.020000 after 100.025000 on line 6"]),
    ({6: IMU_LINE.format(t=100.025)}, 7, ["duplicate IMU epoch 100.025000", "same time as line 6"]),
])
def test_imu_validation(tmp_path, odd, line, words):
    path = write_text(tmp_path / "imu.txt", imu_text(T, odd))
    expect_error(i2nav.read_imu, path, line, *words)


def test_imu_earliest_problem_wins(tmp_path):
    text = imu_text(T, {2: "100.010 1 2 3 4 5\n", 6: "100.03 1 2 3 4 5 zz\n"})
    expect_error(i2nav.read_imu, write_text(tmp_path / "imu.txt", text), 3, "columns")


def test_imu_gap_reports_length(tmp_path):
    times = np.concatenate([T, T[-1] + 0.02 + 0.005 * np.arange(5)])   # a 0.02 s interval
    path = write_text(tmp_path / "imu.txt", "# header\n\n" + imu_text(times))
    msg = expect_error(lambda p: i2nav.read_imu(p, 7, 200), path, 13, "gap of 0.02 s", "after line 12",
                       "nominal interval 0.005 s")
    assert "IMU" in msg
    assert len(i2nav.read_imu(path, 7, 200, max_gap=None)) == 15     # gaps accepted on request


def test_imu_small_jitter_is_not_a_gap(tmp_path):
    times = T + np.array([0, 1, -1, 2, 0, -2, 1, 0, 1, 0]) * 1e-4
    assert len(i2nav.read_imu(write_text(tmp_path / "imu.txt", imu_text(times)), 7, 200)) == 10


def test_imu_columns_and_rate_must_match(tmp_path):
    path = DATA / "ADIS16465_head.txt"
    expect_error(lambda p: i2nav.read_imu(p, columns=7), path, 1, "expected 7 columns", "got 8")
    expect_error(lambda p: i2nav.read_imu(p, rate=100), path, None, "does not match the rate 100 Hz")


def test_empty_and_comment_only_files(tmp_path):
    for text in ["", "\n\n", "# only a comment\n% header\n"]:
        path = write_text(tmp_path / "e.txt", text)
        expect_error(i2nav.read_imu, path, None, "empty IMU file")
        expect_error(i2nav.read_gnss, path, None, "empty GNSS file")
        expect_error(i2nav.read_nav, path, None, "empty nav file")
    expect_error(i2nav.read_imu, tmp_path / "missing.txt", None, "no such file")


def test_comments_headers_and_line_numbers(tmp_path):
    text = ("% GPS time  gx gy gz ax ay az\n# comment\n\n" + imu_text(T[:3])
            + "  # indented comment\r\n" + imu_text(T[3:6]))
    path = write_text(tmp_path / "imu.txt", text)
    imu = i2nav.read_imu(path)
    np.testing.assert_allclose(imu.t, T[:6])
    bad = text.replace(IMU_LINE.format(t=T[4]), IMU_LINE.format(t=T[4]).replace("2e-3", "2e-3q"))
    expect_error(i2nav.read_imu, write_text(tmp_path / "imu.txt", bad), 9, "field 6 is not a number")


GNSS = "{t:.3f} 30.4447860428 114.4718663167 21.1034 {s} 0.009 0.019\n"


@pytest.mark.parametrize("std, words", [("0.000", ["standard deviation must be positive, got 0 (field 5)"]),
                                        ("-0.010", ["must be positive, got -0.01"])])
def test_gnss_std_must_be_positive(tmp_path, std, words):
    text = "".join(GNSS.format(t=t, s=std if i == 2 else "0.010") for i, t in enumerate(range(5)))
    expect_error(i2nav.read_gnss, write_text(tmp_path / "g.txt", text), 3, *words)


def test_gnss_velocity_std_checked_and_columns(tmp_path):
    line = "1.0 30 114 20 0.01 0.01 0.01 1 2 3 0.1 0.1 {s}\n"
    text = line.format(s="0.1") + line.format(s="0.1").replace("1.0", "2.0", 1) + line.format(s="0").replace(
        "1.0", "3.0", 1)
    expect_error(i2nav.read_gnss, write_text(tmp_path / "g.txt", text), 3, "field 13")
    expect_error(i2nav.read_gnss, write_text(tmp_path / "g.txt", "1 2 3 4 5 6 7 8\n"), 1,
                 "expected 7 or 13 columns")
    text = GNSS.format(t=1, s="0.01") + GNSS.format(t=1, s="0.01")
    expect_error(i2nav.read_gnss, write_text(tmp_path / "g.txt", text), 2, "duplicate epoch")


def test_nav_validation(tmp_path):
    row = "2200 {t} 30.4 114.4 20.0 0 0 0 1 2 3\n"
    expect_error(i2nav.read_nav, write_text(tmp_path / "x.nav", row.format(t=1) + row.format(t=0.5)), 2,
                 "time goes backwards")
    expect_error(i2nav.read_nav, write_text(tmp_path / "x.nav", row.format(t=1).replace("2200", "2200.5")), 1,
                 "GPS week must be a non-negative integer")
    expect_error(i2nav.read_nav, write_text(tmp_path / "x.nav", row.format(t=1)[:-6] + "\n"), 1,
                 "expected 11 columns")


# --- atomic writes ------------------------------------------------------------------------
def test_failed_write_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "out.nav"
    i2nav.write_imu(path, random_imu(20))
    before = path.read_bytes()

    def broken_fsync(fd):
        raise OSError("disk full")
    monkeypatch.setattr(tp.os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        i2nav.write_imu(path, random_imu(5000))
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["out.nav"]          # no temporary file left behind


def test_bad_data_never_creates_a_file(tmp_path):
    bad = ImuData(np.arange(3.0), np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dtheta"):
        i2nav.write_imu(tmp_path / "imu.txt", bad)
    assert os.listdir(tmp_path) == []


def test_written_file_keeps_permissions(tmp_path):
    path = tmp_path / "imu.txt"
    i2nav.write_imu(path, random_imu(5))
    os.chmod(path, 0o640)
    i2nav.write_imu(path, random_imu(6))
    assert path.stat().st_mode & 0o777 == 0o640


# --- the synthetic drive files (first lines) ---------------------------------------------
def test_synthetic_adis16465_head():
    path = DATA / "ADIS16465_head.txt"
    imu = i2nav.read_imu(path, 8, 200)
    ref = np.loadtxt(path)
    assert len(imu) == 2000
    np.testing.assert_array_equal(imu.t, ref[:, 0])
    np.testing.assert_array_equal(imu.dtheta, ref[:, 1:4])
    np.testing.assert_array_equal(imu.dvel, ref[:, 4:7])
    np.testing.assert_array_equal(imu.odometer, ref[:, 7])
    assert imu.t0 == pytest.approx(ref[0, 0] - 0.005) and imu.rate == pytest.approx(200)
    # at rest the accelerometers read about -g dt along z
    assert np.mean(imu.dvel[:200, 2]) / 0.005 == pytest.approx(-9.79, abs=0.05)


def test_synthetic_a15_head_and_rewrite(tmp_path):
    imu = i2nav.read_imu(DATA / "Leador-A15_head.txt", 7, 200)
    assert len(imu) == 400 and imu.odometer is None
    i2nav.write_imu(tmp_path / "a15.txt", imu)
    assert (tmp_path / "a15.txt").read_bytes() == (DATA / "Leador-A15_head.txt").read_bytes()

    nav = i2nav.read_nav(DATA / "truth_head.nav")
    assert nav.week == 2200 and len(nav) == 400
    assert np.degrees(nav.lat[0]) == pytest.approx(30.4447873701)
    i2nav.write_nav(tmp_path / "t.nav", nav)
    assert (tmp_path / "t.nav").read_bytes() == (DATA / "truth_head.nav").read_bytes()

    g = i2nav.read_gnss(DATA / "GNSS-RTK_head.txt")
    assert len(g) == 20 and g.vel_n is None
    np.testing.assert_allclose(np.diff(g.t), 1.0)
    assert np.degrees(g.lat[0]) == pytest.approx(30.4447860428, abs=1e-10)
