"""OB_GINS configs (fusion.io.obgins_yaml) and the odometer: / nhc: sections of KF-GINS
configs: read into fusion's Config, the initial state from the data when OB_GINS gives none,
bad values as file:line errors (exit 2)."""
import numpy as np
import pytest

from fusion import earth
from fusion.errors import InputError

OBGINS = """imufile: "imu.txt"
gnssfile: "gnss.txt"
outputpath: "."
windows: 30
starttime: {start}
endtime: 0
initvel: [0, 0, 0]
{initatt}
imudatalen: 8
imudatarate: 200
isearth: true
antlever: [0.30, -0.25, -1.10]
odolever: [0.0, -0.8, 0.35]
bodyangle: [0.0, -0.30, -1.09]
odometer:
    isuseodo: true
    std: [0.05, 0.08, 0.09]
    srw: 1000
imumodel:
    arw: 0.15
    vrw: 0.1
    gbstd: 5.0
    abstd: 100.0
    corrtime: 1.0
isuseoutage: false
gnssthreshold: 20.0
"""


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from fusion.simulate import write_dataset
    out = tmp_path_factory.mktemp("obgins")
    paths = write_dataset(out, profile="car", grade="tactical", seed=4, duration=70.0, quiet=True, odometer=True)
    return out, paths["flight"]


def _write(folder, name, text):
    p = folder / name
    p.write_text(text)
    return p


def test_obgins_config_reads_odometer_and_starts_at_the_first_fix(sim):
    from fusion.io.detect import detect_format
    from fusion.pipeline import load
    folder, fl = sim
    start = fl.truth.t[0] + 2.3
    p = _write(folder, "ob_gins.yaml", OBGINS.format(start=start, initatt="initatt: [0, 0, 80]"))
    assert detect_format(p) == "kfgins"                  # the config path (a YAML), read by content
    flight, init, cfg = load(p)
    o = cfg.odometer
    assert o.use_odometer and o.nhc and o.std == 0.05 and o.nhc_std == (0.08, 0.09)
    np.testing.assert_allclose(o.lever, [0.0, -0.8, 0.35])
    np.testing.assert_allclose(o.bodyangle, np.radians([0.0, -0.30, -1.09]))
    assert o.scale_std == pytest.approx(1e-3)
    assert cfg.gravity_model == "grs80" and np.isinf(cfg.end_time)
    # OB_GINS's rule: the first GNSS fix at or after starttime, the IMU at the antenna minus
    # the lever arm (the car is at rest there, heading 80 deg as initatt says)
    assert init.t == pytest.approx(np.ceil(start))
    j = int(np.searchsorted(fl.truth.t, init.t - 1e-6))
    d = earth.geodetic_to_ecef(init.lat, init.lon, init.h) - earth.geodetic_to_ecef(
        fl.truth.lat[j], fl.truth.lon[j], fl.truth.h[j])
    assert np.linalg.norm(d) < 0.15                      # 2 / 4 cm GNSS noise
    assert flight.imu.odometer is not None


def test_obgins_config_without_initatt_aligns(sim):
    """No initatt: leveling at the 30 s standstill of the car (roll / pitch from gravity to
    ~ accelerometer bias / g = 0.3 mg -> 0.02 deg), heading from the GNSS velocity once it moves."""
    from fusion.pipeline import load
    folder, fl = sim
    p = _write(folder, "ob_gins_align.yaml", OBGINS.format(start=fl.truth.t[0], initatt=""))
    flight, init, cfg = load(p)
    j = int(np.searchsorted(fl.truth.t, init.t - 1e-6))
    assert np.all(np.abs(np.degrees(init.euler[:2] - fl.truth.euler[j, :2])) < 0.1)
    dyaw = np.degrees(np.angle(np.exp(1j * (init.euler[2] - fl.truth.euler[j, 2]))))
    assert abs(dyaw) < 3.0 * np.degrees(init.att_std[2]) + 0.5


@pytest.mark.parametrize("old,new,line,needle", [
    ("    std: [0.05, 0.08, 0.09]", "    std: [0.05, -1, 0.09]", 17, "negative"),
    ("imudatalen: 8", "imudatalen: 9", 9, "7 or 8"),
    ("bodyangle: [0.0, -0.30, -1.09]", "bodyangle: [0.0, 0.0, 500]", 14, "180"),
    ("    srw: 1000", "    srw: 1000\n    sw: 3", 19, "did you mean srw"),
    ("    corrtime: 1.0", "    corrtime: -1.0", 24, "positive"),
    ("odolever: [0.0, -0.8, 0.35]", "odolever: [0.0, -0.8]", 13, "3 numbers"),
])
def test_bad_values_name_file_and_line(sim, tmp_path, old, new, line, needle):
    from fusion.cli import main
    from fusion.pipeline import load
    folder, fl = sim
    text = OBGINS.format(start=fl.truth.t[0], initatt="initatt: [0, 0, 80]").replace("imu.txt", str(folder / "imu.txt"))
    text = text.replace("gnss.txt", str(folder / "gnss.txt"))
    assert old in text
    p = _write(tmp_path, "bad.yaml", text.replace(old, new))
    with pytest.raises(InputError) as e:
        load(p)
    assert e.value.line == line and needle in e.value.problem, str(e.value)
    assert main(["filter", str(p), "--out", str(tmp_path / "x.nav"), "--quiet"]) == 2
    assert not (tmp_path / "x.nav").exists()


def test_kfgins_config_odometer_sections(sim, tmp_path):
    """fusion's own KF-GINS config takes the same odometer: block and an nhc: block."""
    from fusion.io.kfgins_yaml import load_config
    folder, _ = sim
    full = (folder / "config.yaml").read_text()
    assert "imudatalen: 8" in full
    # the simulated dataset's config enables its wheel-speed sensor (written and read back)
    o = load_config(folder / "config.yaml").odometer
    assert o.use_odometer and o.nhc and np.allclose(o.lever, [0, -0.8, 0.35]) and o.scale_std == pytest.approx(1e-3)
    text = full.split("# odometer (8th")[0]
    assert load_config(_write(folder, "no_odo.yaml", text)).odometer is None
    p = _write(folder, "with_odo.yaml", text + "odometer:\n  std: 0.04\n  srw: 500\n  lever: [0, -0.8, 0.35]\n"
                                               "nhc:\n  std: [0.05, 0.06]\n")
    cfg = load_config(p)
    o = cfg.odometer
    assert o.use_odometer and o.nhc and o.std == pytest.approx(0.04) and o.nhc_std == (0.05, 0.06)
    assert o.scale_std == pytest.approx(5e-4) and np.allclose(o.lever, [0, -0.8, 0.35])
    p = _write(folder, "nhc_only.yaml", text + "nhc:\n  std: 0.1\n")
    o = load_config(p).odometer
    assert o.nhc and not o.use_odometer
    p = _write(folder, "bad_nhc.yaml", text + "nhc:\n  std: -0.1\n")
    with pytest.raises(InputError) as e:
        load_config(p)
    assert "nhc.std" in str(e.value) and e.value.line is not None
