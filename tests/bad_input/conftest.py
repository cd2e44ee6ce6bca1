"""Fixtures of the bad-input catalogue: mutated copies of ``data/sample_flight`` in a
temporary folder, and an old output a failing run must leave alone."""
from __future__ import annotations

import shutil

import pytest

from .helpers import OLD, SAMPLE


@pytest.fixture
def flight(tmp_path):
    """A copy of the sample flight (config, IMU, GNSS): mutate its files, run the config."""
    d = tmp_path / "flight"
    d.mkdir()
    for name in ("config.yaml", "imu.txt", "gnss.txt", "zupt.txt"):
        shutil.copy(SAMPLE / name, d / name)
    return d


@pytest.fixture
def short_flight(flight):
    """The sample flight cut to its first 10 s (IMU and config): runs to completion in a
    second or two."""
    imu = (flight / "imu.txt").read_text().splitlines(keepends=True)[:2000]
    (flight / "imu.txt").write_text("".join(imu))
    cfg = (flight / "config.yaml").read_text().replace("endtime: 300120", "endtime: 300010")
    (flight / "config.yaml").write_text(cfg)
    return flight


@pytest.fixture
def old_out(tmp_path):
    """An existing output file with known content: a failing run must not touch it."""
    p = tmp_path / "out" / "result.nav"
    p.parent.mkdir()
    p.write_bytes(OLD)
    return p
