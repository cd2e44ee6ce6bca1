"""The catalogue of bad input files, faults and output paths (issue 11): each case runs the
``fusion`` command as a user would and asserts the exit code, the message (file, line,
problem), that no traceback is printed, and what became of ``--out``.

Fixed cases: impossible IMU values (1e300), a GNSS fix 1000 km off (the batch is not
pulled), an out-of-range latitude, 1 MB of NUL bytes (short message), a 2 GB sparse file
(fails fast), valid data followed by many blank lines (bounded memory), ``--out`` a folder /
read-only folder / device / FIFO, a zip bomb, ``report --labels``/``--skip``, a last row cut
inside its last number, a ``.ulg`` cut in half. Kept good cases: a non-numeric field, a
wrong column count, time going backwards, a missing file.
"""
from __future__ import annotations

import os
import stat
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from datapaths import shared_path

from .helpers import OLD, SAMPLE, assert_clean_error, run_cli, set_field



# --- physically impossible values --------------------------------------------------------
def test_imu_value_1e300_is_an_error_at_its_line(flight, old_out):
    set_field(flight / "imu.txt", 8000, 5, "1e300")
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", old_out)
    assert_clean_error(rc, err, f"{flight / 'imu.txt'}:8000:", "specific force", "beyond any IMU")
    assert old_out.read_bytes() == OLD


def test_gyro_rate_beyond_physics_names_the_field(flight, old_out):
    set_field(flight / "imu.txt", 100, 3, "1.0")          # 1 rad in 5 ms = 11,459 deg/s
    rc, _, err = run_cli("navigate", flight / "config.yaml", "--out", old_out)
    assert_clean_error(rc, err, "imu.txt:100:", "angular rate", "field 3")
    assert old_out.read_bytes() == OLD


def test_gnss_latitude_95_deg(flight, old_out):
    set_field(flight / "gnss.txt", 90, 2, "95")
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", old_out)
    assert_clean_error(rc, err, f"{flight / 'gnss.txt'}:90:", "latitude 95 deg out of range [-90, 90]")
    assert old_out.read_bytes() == OLD


@pytest.mark.parametrize("field, value, what", [(3, "-400", "longitude"), (4, "3e7", "height"),
                                                (8, "1e5", "north velocity")])
def test_gnss_values_out_of_range(flight, field, value, what):
    from fusion.errors import InputError
    from fusion.io.i2nav import read_gnss
    set_field(flight / "gnss.txt", 90, field, value)
    with pytest.raises(InputError, match=f"gnss.txt:90: {what} .* out of range"):
        read_gnss(flight / "gnss.txt")


def test_one_gnss_fix_1000_km_off_does_not_pull_the_batch(flight, tmp_path):
    """Line 90 moved 9 deg north: the batch smoother's screening rejects that fix (and says
    so); the result stays at the clean run's centimetre level against the truth."""
    from fusion.io.i2nav import read_nav
    from fusion.metrics import nav_errors, summary
    lines = (flight / "gnss.txt").read_text().splitlines(keepends=True)
    f = lines[89].split()
    f[1] = f"{float(f[1]) + 9.0:.11f}"
    lines[89] = " ".join(f) + "\n"
    (flight / "gnss.txt").write_text("".join(lines))
    out = tmp_path / "s.nav"
    rc, _, err = run_cli("smooth", flight / "config.yaml", "--out", out)
    assert rc == 0, err
    assert "GNSS screening: 1 of 120 fixes rejected" in err and "300090.000" in err
    rms = summary(nav_errors(read_nav(out), read_nav(SAMPLE / "truth.nav")))["rms"]
    assert rms["horizontal"] < 0.1 and rms["down"] < 0.1          # 25 km before the screening


# --- sizes and junk ----------------------------------------------------------------------
def test_nul_bytes_message_is_short(flight, old_out):
    (flight / "imu.txt").write_bytes(b"\0" * (1 << 20))
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", old_out)
    line = assert_clean_error(rc, err, "imu.txt:1:", "not a number")
    assert len(line) - len(str(flight / "imu.txt")) < 120          # was 4 MB
    assert old_out.read_bytes() == OLD


def test_sparse_2gb_imu_file_fails_fast(flight, old_out):
    """``truncate -s 2G``: no line end in the first MiB; fails after one block (it hung for
    > 400 s at 6.5 GB). Bounded by a timeout and a 2 GB address-space cap."""
    imu = flight / "imu.txt"
    imu.unlink()
    with open(imu, "wb") as fh:
        fh.truncate(2 << 30)
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", old_out, timeout=60, mem_limit=2 << 30)
    assert_clean_error(rc, err, "imu.txt:1:", "not a number")
    assert old_out.read_bytes() == OLD
    rc, _, err = run_cli("filter", imu, "--out", old_out, timeout=60, mem_limit=2 << 30)   # as a log
    assert_clean_error(rc, err, str(imu), "unknown log format")


def test_valid_data_then_many_blank_lines_runs_in_bounded_memory(short_flight, tmp_path):
    """64 MB of blank lines after the data: the old parser sized its table by the line count
    (64 M lines x 8 columns = 5 GB; 112 GiB for 2 GB of blank lines). Now it grows with the
    data rows: the run fits a 3 GB address space (a normal run needs ~1.5 GB of it)."""
    with open(short_flight / "imu.txt", "ab") as fh:
        fh.write(b"\n" * (64 << 20))
    out = tmp_path / "n.nav"
    rc, _, err = run_cli("navigate", short_flight / "config.yaml", "--out", out, mem_limit=3 << 30)
    assert rc == 0, err
    assert len(out.read_text().splitlines()) == 1999


def test_textparse_table_grows_with_data_rows_only(tmp_path):
    from fusion.io.textparse import parse_table
    p = tmp_path / "t.txt"
    p.write_bytes(b"1 2 3\n" + b"\n" * (1 << 22) + b"# comment\n4 5 6\n")
    tab = parse_table(p, 8)
    assert len(tab) == 2 and list(tab.lines) == [1, 2 + (1 << 22) + 1]
    assert tab.values.base is None or tab.values.base.shape[0] <= 1024    # not 4 M rows


def test_log_tables_stream_past_blank_lines():
    """The log readers' tables (InertialNav, KITTI) use the same block parser: 4 M blank
    lines cost no rows; a junk field stops at once with a short quote."""
    from fusion.errors import InputError
    from fusion.io import _logutil as U
    vals, lines = U.parse_numeric(b"1 2 3\n" + b"\n" * (1 << 22) + b"4 5 6\n", "IMU.txt", 3)
    assert vals.shape == (2, 3) and list(lines) == [1, (1 << 22) + 2]
    with pytest.raises(InputError, match=r"IMU.txt:2: field 1 is not a number: '(\\x00){13}'\.\.\. \(truncated"):
        U.parse_numeric(b"1 2 3\n" + b"\0" * (1 << 20), "IMU.txt", 3)


def test_zip_bomb_is_refused_before_extraction(tmp_path, old_out):
    """IMU.txt of 32 MiB of one byte deflates ~1000:1 (the issue's bomb: 4.4 MB -> 2.15 GB,
    18.5 GB peak): refused from the declared sizes, before reading."""
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("IMU.txt", b"0" * (32 << 20))
        z.writestr("GPS.txt", b"")
    rc, _, err = run_cli("filter", bomb, "--out", old_out, mem_limit=3 << 30)
    assert_clean_error(rc, err, f"{bomb}!IMU.txt", "zip bomb", "refused")
    assert old_out.read_bytes() == OLD


def test_zip_member_larger_than_declared_is_refused(tmp_path):
    from fusion.errors import InputError
    from fusion.io import _logutil as U
    z = tmp_path / "lie.zip"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("IMU.txt", b"1 2 3 4 5 6 7 8\n" * 100)
    m = U.Members(z)
    m._zip.getinfo("IMU.txt").file_size = 10          # a header that lies about the size: no more is read
    with pytest.raises(InputError, match="declared 10 bytes|cannot extract"):
        m.read("IMU.txt")


# --- output paths ------------------------------------------------------------------------
def test_out_is_a_folder(flight, tmp_path):
    rc, _, err = run_cli("online", flight / "config.yaml", "--out", tmp_path)
    assert_clean_error(rc, err, str(tmp_path), "is a folder", "nothing was run")


@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_out_is_a_device_or_fifo(flight, tmp_path, kind):
    if kind == "device":
        target = Path("/dev/null")
    else:
        target = tmp_path / "pipe"
        os.mkfifo(target)
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", target)
    assert_clean_error(rc, err, str(target), "FIFO" if kind == "fifo" else "device", "nothing was run")
    assert stat.S_ISFIFO(os.stat(target).st_mode) if kind == "fifo" else stat.S_ISCHR(os.stat(target).st_mode)


def test_out_in_a_read_only_folder(tmp_path):
    """A 0555 folder; root writes there, so as root the folder is /sys (not writable for
    anyone: sysfs refuses new files)."""
    if os.geteuid() == 0:
        target = Path("/sys/fusion_result.nav")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        os.chmod(ro, 0o555)
        target = ro / "x.nav"
    try:
        rc, _, err = run_cli("filter", SAMPLE / "config.yaml", "--out", target)
        assert_clean_error(rc, err, str(target), "not writable", "nothing was run")
        assert not target.exists()
    finally:
        if target.parent != Path("/sys"):
            os.chmod(target.parent, 0o755)


def test_out_below_a_file(flight):
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", flight / "imu.txt" / "x.nav")
    assert_clean_error(rc, err, "is a file, not a folder")


def test_non_finite_estimate_is_never_written(tmp_path):
    """The .nav writer's last guard: a NaN row raises, the old file stays."""
    from fusion.errors import NonFiniteOutputError
    from fusion.io.i2nav import read_nav, write_nav
    traj = read_nav(SAMPLE / "truth.nav")
    traj.h = traj.h.copy()
    traj.h[7000] = np.nan
    p = tmp_path / "r.nav"
    p.write_bytes(OLD)
    with pytest.raises(NonFiniteOutputError, match=r"output row 7001"):
        write_nav(p, traj)
    assert p.read_bytes() == OLD and list(tmp_path.iterdir()) == [p]


def test_log_imu_sample_beyond_physics_is_rejected_and_counted():
    """For a log the impossible sample is replaced by its neighbours' rates and counted."""
    from fusion.io._logutil import reject_impossible
    from fusion.types import ImuData
    n = 1000
    t = np.arange(1, n + 1) * 0.01
    dth = np.tile([1e-4, 0.0, 0.0], (n, 1))
    dv = np.tile([0.0, 0.0, -0.0981], (n, 1))
    dv[500, 2], dth[700, 1] = 1e300, np.nan
    imu, bad = reject_impossible(ImuData(t, dth, dv, None, 0.0))
    assert list(bad) == [500, 700]
    np.testing.assert_allclose(imu.dvel[500], [0, 0, -0.0981])
    np.testing.assert_allclose(imu.dtheta[700], [1e-4, 0, 0])


# --- report options ----------------------------------------------------------------------
def test_report_labels_count_and_skip(tmp_path):
    nav = SAMPLE / "truth.nav"
    out = tmp_path / "rep"
    rc, _, err = run_cli("report", nav, nav, "--reference", nav, "--labels", "one", "--out", out)
    assert_clean_error(rc, err, "--labels", "1 label(s) for 2 result(s)")
    rc, _, err = run_cli("report", nav, "--reference", nav, "--skip", "1e6", "--out", out)
    assert_clean_error(rc, err, "--skip", "leaves nothing", "119.99")
    rc, _, err = run_cli("report", nav, "--reference", nav, "--skip", "-1", "--out", out)
    assert_clean_error(rc, err, "--skip must be a non-negative")
    assert not out.exists()


# --- truncated files (warnings) ----------------------------------------------------------
def test_last_row_cut_inside_its_last_number_warns(short_flight, tmp_path):
    imu = short_flight / "imu.txt"
    data = imu.read_bytes()
    imu.write_bytes(data[:-6])                   # '...-4.889e-02\n' -> '...-4.88'
    rc, _, err = run_cli("navigate", short_flight / "config.yaml", "--out", tmp_path / "n.nav")
    assert rc == 0, err
    assert f"{imu}:2000: the last line has no line end and a shorter last field" in err


def test_ulog_cut_in_half_warns():
    from fusion.io.ulog import cut_inside_message
    src = shared_path("data/px4_ulog/sample_log_small.ulg")
    with tempfile.TemporaryDirectory() as d:
        half = Path(d) / "half.ulg"
        data = src.read_bytes()
        half.write_bytes(data[:len(data) // 2])
        assert cut_inside_message(src) == 0
        assert cut_inside_message(half) > 0
        with pytest.warns(UserWarning, match="truncated log: the file ends inside its last message"):
            from fusion.io.ulog import read_ulog
            f = read_ulog(half)
        assert f.meta["truncated"] and len(f.imu) > 100


# --- good cases kept ---------------------------------------------------------------------
@pytest.mark.parametrize("mutate, needle", [
    (lambda f: set_field(f / "imu.txt", 1234, 4, "abc"), "imu.txt:1234: field 4 is not a number: 'abc'"),
    (lambda f: (f / "imu.txt").unlink(), "config.yaml:4: imupath: no such file"),
])
def test_good_errors_stay_good(flight, old_out, mutate, needle):
    mutate(flight)
    rc, _, err = run_cli("filter", flight / "config.yaml", "--out", old_out)
    assert_clean_error(rc, err, needle)
    assert old_out.read_bytes() == OLD


@pytest.mark.parametrize("mutate, needle", [
    (lambda f: set_field(f / "gnss.txt", 7, 5, "nan"), "gnss.txt:7: field 5 is not finite"),
    (lambda f: set_field(f / "imu.txt", 300, 1, "300000.1"), "imu.txt:300: time goes backwards"),
    (lambda f: (f / "gnss.txt").write_text((f / "gnss.txt").read_text().replace(" 0.050000 0.050000 0.100000 ",
                                                                                " 0.050000 ", 1)),
     "gnss.txt:1: expected 7 or 13 columns in a GNSS file, got 11"),
])
def test_good_reader_errors_stay_good(flight, mutate, needle):
    from fusion.errors import InputError
    from fusion.io.i2nav import read_gnss, read_imu
    mutate(flight)
    with pytest.raises(InputError) as e:
        read_imu(flight / "imu.txt")
        read_gnss(flight / "gnss.txt")
    assert needle in str(e.value)


def test_report_against_a_reference_a_megametre_away_warns(tmp_path):
    """The result is the truth moved 9 deg north: the summary questions the reference."""
    import dataclasses
    from fusion.io.i2nav import read_nav, write_nav
    from fusion.report import report
    truth = read_nav(SAMPLE / "truth.nav")
    k = slice(0, 2000)
    ref = dataclasses.replace(truth, t=truth.t[k], lat=truth.lat[k], lon=truth.lon[k], h=truth.h[k],
                              vel_n=truth.vel_n[k], euler=truth.euler[k])
    far = dataclasses.replace(ref, lat=ref.lat + np.radians(9.0))
    write_nav(tmp_path / "ref.nav", ref)
    write_nav(tmp_path / "far.nav", far)
    with pytest.warns(UserWarning, match=r"horizontal RMS (99|100)\d km against the reference: is it the reference"):
        report([tmp_path / "far.nav"], tmp_path / "ref.nav", tmp_path / "rep", quiet=False)
