"""A complete simulated run: exact truth, corrupted IMU, GNSS, standstills -> ``Flight``,
and the dataset writer behind ``fusion simulate`` (i2Nav files + KF-GINS config)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from fusion import sensors
from fusion.config import Config
from fusion.io.i2nav import write_gnss, write_imu, write_nav
from fusion.io.kfgins_yaml import write_config
from fusion.io.textparse import write_table
from fusion.odometer import OdometerOptions
from fusion.simulate.gnss import gnss_epochs, gnss_fixes, standstill
from fusion.simulate.imu import exact_imu, truth_trajectory
from fusion.simulate.kinematics import Kinematics, NedKinematics
from fusion.simulate.odometer import OdometerSim, wheel_speed
from fusion.simulate.segments import PROFILES, Profile
from fusion.types import Flight, ImuData

WEEK = 2200                  #: GPS week of simulated runs
SOW0 = 300000.0              #: seconds of week at the start of a simulated run

#: per-profile defaults: antenna lever arm (body, m), GNSS NED position / velocity std
PROFILE_DEFAULTS = {
    "flight": dict(antlever=(1.20, 0.10, -0.90), pos_std=(0.05, 0.05, 0.10), vel_std=(0.03, 0.03, 0.05)),
    "car": dict(antlever=(0.30, -0.25, -1.10), pos_std=(0.02, 0.02, 0.04), vel_std=(0.02, 0.02, 0.03)),
}
_GENERIC = dict(antlever=(0.0, 0.0, 0.0), pos_std=(0.05, 0.05, 0.10), vel_std=(0.03, 0.03, 0.05))


def make_kinematics(profile="flight", duration=None) -> Kinematics:
    """Kinematics from a profile name (``flight``, ``car``), a :class:`Profile` or a :class:`Kinematics`."""
    if isinstance(profile, Kinematics):
        return profile
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"unknown profile {profile!r}; choose one of {tuple(PROFILES)}")
        profile = PROFILES[profile](duration)
    if isinstance(profile, Profile):
        return NedKinematics(profile)
    raise TypeError(f"cannot simulate a {type(profile).__name__}")


def simulate(profile="flight", grade: str = "tactical", seed: int = 1, duration: float | None = None,
             imu_rate: float = 200.0, gnss_rate: float = 1.0, gravity_model: str = "wgs84",
             antlever=None, gnss_pos_std=None, gnss_vel_std=None, outages=(), glitches=(),
             error_model=None, week: int = WEEK, sow0: float = SOW0, nodes: int = 5, odometer=None) -> Flight:
    """Simulate a run with exact truth on the rotating WGS84 Earth.

    Parameters
    ----------
    profile : "flight", "car", a :class:`~fusion.simulate.segments.Profile` or any
        :class:`~fusion.simulate.kinematics.Kinematics` (e.g. :func:`polar_crossing`).
    grade : IMU grade of :func:`fusion.sensors.preset`; "perfect" also makes GNSS error-free.
    seed : seeds the sensor errors and the GNSS noise.
    duration : run length [s] (default: the profile's own).
    imu_rate, gnss_rate : [Hz]. gravity_model : "wgs84" | "grs80" | "zonal".
    antlever : GNSS antenna lever arm, body [m]; gnss_pos_std, gnss_vel_std : NED std.
    outages : (start, end) windows [s from the start] without GNSS; glitches : see
        :func:`~fusion.simulate.gnss.gnss_fixes`.
    error_model : an explicit :class:`fusion.sensors.ImuErrorModel` instead of ``grade``.
    week, sow0 : GPS week and seconds of week of the start. nodes : Gauss-Legendre nodes.
    odometer : a wheel-speed sensor (:class:`fusion.simulate.odometer.OdometerSim`, a dict
        of its fields, or True for the car's default): ``imu.odometer`` is its reading
        (scale error and noise; exact with grade "perfect"), ``meta["odometer"]`` its
        settings and ``meta["odometer_exact"]`` the true speed. None: no odometer.

    Returns
    -------
    Flight with ``imu`` (measured increments), ``gnss``, ``truth`` (at the IMU epochs,
    with the true sensor biases and scale factors; ``truth.meta`` has ECEF ``p_e``,
    ``v_e``, ``R_eb``), ``zupt`` and ``meta``:
    ``antlever``, ``grade``, ``seed``, ``gravity_model``, ``imu_errors`` (the true sensor
    errors of :func:`fusion.sensors.corrupt`), ``error_model``, ``imu_exact`` (the error-free
    ImuData) and ``kinematics`` (to evaluate the exact state at any time).
    """

    kin = make_kinematics(profile, duration)
    name = kin.name
    T = kin.duration if duration is None else min(float(duration), kin.duration)
    n = int(np.floor(T * imu_rate + 1e-9))
    defaults = PROFILE_DEFAULTS.get(name, _GENERIC)
    antlever = np.asarray(defaults["antlever"] if antlever is None else antlever, float)
    pos_std = np.asarray(defaults["pos_std"] if gnss_pos_std is None else gnss_pos_std, float)
    vel_std = np.asarray(defaults["vel_std"] if gnss_vel_std is None else gnss_vel_std, float)

    exact = exact_imu(kin, imu_rate, n, t_offset=sow0, nodes=nodes, gravity_model=gravity_model)
    truth = truth_trajectory(kin, (np.arange(n) + 1.0) / imu_rate, t_offset=sow0, week=week)
    truth.t = exact.t.copy()

    model = sensors.preset(grade) if error_model is None else error_model
    perfect = error_model is None and grade == "perfect"
    rng_imu, rng_gnss = np.random.default_rng(seed).spawn(2)
    if perfect:
        dth, dv = exact.dtheta.copy(), exact.dvel.copy()
        z = np.zeros((n, 3))
        errors = dict(gyro_bias=z, accel_bias=z.copy(), gyro_scale=np.zeros(3), accel_scale=np.zeros(3),
                      gyro_misalignment=np.zeros((3, 3)), accel_misalignment=np.zeros((3, 3)))
    else:
        dth, dv, errors = sensors.corrupt(exact.dtheta, exact.dvel, 1.0 / imu_rate, model, rng_imu)
    imu = ImuData(exact.t.copy(), dth, dv, t0=exact.t0)
    sensor = OdometerSim.of(odometer)
    odo_meta = {}
    if sensor is not None:
        if perfect:
            sensor = OdometerSim(lever=sensor.lever, scale=0.0, std=0.0)
        rng_odo = np.random.default_rng([int(seed), 0x0D0])     # its own stream: IMU and GNSS unchanged
        imu.odometer, odo_exact = wheel_speed(kin, exact.t - sow0, 1.0 / imu_rate, sensor, rng_odo)
        odo_meta = dict(odometer=dict(lever=np.asarray(sensor.lever, float), scale=float(sensor.scale),
                                      std=float(sensor.std)), odometer_exact=odo_exact)
    truth.gyro_bias, truth.accel_bias = np.asarray(errors["gyro_bias"]), np.asarray(errors["accel_bias"])
    truth.gyro_scale = np.tile(np.asarray(errors["gyro_scale"], float), (n, 1))
    truth.accel_scale = np.tile(np.asarray(errors["accel_scale"], float), (n, 1))

    tg = gnss_epochs(1.0 / imu_rate, n / imu_rate, gnss_rate, sow0)
    gnss = gnss_fixes(kin, tg, antlever, pos_std, vel_std, rng=None if perfect else rng_gnss,
                      outages=outages, glitches=glitches, t_offset=sow0)
    zupt = standstill(kin, sow0)
    zupt = zupt[zupt[:, 0] < sow0 + T]
    zupt[:, 1] = np.minimum(zupt[:, 1], sow0 + T)
    meta = dict(source="fusion.simulate", profile=name, grade=grade if error_model is None else model.name,
                seed=seed, gravity_model=gravity_model, antlever=antlever, imu_rate=float(imu_rate),
                gnss_rate=float(gnss_rate), week=week, time_system="GPS seconds of week",
                imu_errors=errors, error_model=model, imu_exact=exact, kinematics=kin, sow0=sow0,
                outages=[(a + sow0, b + sow0) for a, b in outages], glitches=list(glitches), **odo_meta)
    return Flight(imu, gnss, truth, zupt, meta)


def flight_config(flight: Flight, folder=".", imu_name="imu.txt", gnss_name="gnss.txt", output="output") -> Config:
    """A KF-GINS-style :class:`~fusion.config.Config` for a simulated flight in ``folder``.

    Initial state = the truth at the first IMU epoch (``starttime``), IMU noise from the
    grade's error model, initial sensor-error sigmas from its turn-on figures; the file
    paths are ``folder / name`` (the YAML writer makes them relative to the config).
    """
    folder = Path(folder).resolve()
    tr, m = flight.truth, flight.meta
    model = m["error_model"]
    ini = model.init_std()
    pos_std = np.asarray(flight.gnss.pos_std[0] if len(flight.gnss) else (0.1, 0.1, 0.2), float)
    return Config(
        imu_path=folder / imu_name, gnss_path=folder / gnss_name, output_path=folder / output,
        imu_columns=8 if flight.imu.odometer is not None else 7, imu_rate=m["imu_rate"],
        start_time=float(tr.t[0]), end_time=float(tr.t[-1]),
        init_pos=np.array([tr.lat[0], tr.lon[0], tr.h[0]]), init_vel=np.array(tr.vel_n[0]),
        init_att=np.array(tr.euler[0]),
        init_pos_std=pos_std, init_vel_std=np.full(3, 0.05), init_att_std=np.deg2rad([0.1, 0.1, 0.5]),
        init_gyro_bias=np.zeros(3), init_accel_bias=np.zeros(3),
        init_gyro_scale=np.zeros(3), init_accel_scale=np.zeros(3),
        init_gyro_bias_std=ini["gyro_bias"], init_accel_bias_std=ini["accel_bias"],
        init_gyro_scale_std=ini["gyro_scale"], init_accel_scale_std=ini["accel_scale"],
        noise=model.to_noise(), antlever=np.asarray(m["antlever"], float),
        gravity_model=m["gravity_model"], earth_model="rotating",
        extra=dict(simulated=dict(profile=m["profile"], grade=m["grade"], seed=m["seed"])),
        odometer=_odometer_options(m))


def _odometer_options(meta):
    """The aiding options of a simulated wheel-speed sensor (None without one): its lever
    arm, 5 cm/s forward noise (the sensor's 2 cm/s with margin), its scale error as the
    scale uncertainty, NHC on."""
    sim = meta.get("odometer")
    if sim is None:
        return None
    return OdometerOptions(lever=sim["lever"], std=0.05, scale_std=max(abs(sim["scale"]), 1e-4))


def write_dataset(out, profile="flight", grade: str = "tactical", seed: int = 1, duration: float | None = None,
                  quiet: bool = False, **kwargs) -> dict:
    """Simulate (:func:`simulate`) and write the run to folder ``out`` in the i2Nav formats.

    Files: ``imu.txt`` (seconds of week, dtheta xyz [rad], dvel xyz [m/s]), ``gnss.txt``
    (13 columns: time, lat, lon [deg], h, NED std, NED velocity, NED velocity std),
    ``truth.nav`` (11 columns), ``imu_error_truth.txt`` (time, true gyro bias [deg/h],
    accel bias [mGal]; scale factors and misalignments in the header), ``zupt.txt``
    (standstill intervals) and ``config.yaml`` (KF-GINS style, initial state = truth).

    Returns
    -------
    dict of the written paths, plus ``"flight"``: the simulated :class:`Flight`.
    """

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fl = simulate(profile, grade=grade, seed=seed, duration=duration, **kwargs)
    paths = {k: out / v for k, v in dict(imu="imu.txt", gnss="gnss.txt", truth="truth.nav",
                                          errors="imu_error_truth.txt", zupt="zupt.txt",
                                          config="config.yaml").items()}
    write_imu(paths["imu"], fl.imu)
    write_gnss(paths["gnss"], fl.gnss)
    write_nav(paths["truth"], fl.truth)
    e = fl.meta["imu_errors"]
    R2DH = 180.0 / np.pi * 3600.0
    hdr = (f"fusion.simulate sensor-error truth: profile {fl.meta['profile']}, grade {fl.meta['grade']}, "
           f"seed {seed}\n"
           f"gyro_scale_ppm {' '.join(f'{x:.6f}' for x in np.asarray(e['gyro_scale']) * 1e6)}\n"
           f"accel_scale_ppm {' '.join(f'{x:.6f}' for x in np.asarray(e['accel_scale']) * 1e6)}\n"
           f"gyro_misalignment_urad {' '.join(f'{x:.6f}' for x in np.ravel(e['gyro_misalignment']) * 1e6)}\n"
           f"accel_misalignment_urad {' '.join(f'{x:.6f}' for x in np.ravel(e['accel_misalignment']) * 1e6)}\n"
           "columns: seconds_of_week gyro_bias_x_y_z[deg/h] accel_bias_x_y_z[mGal]")
    write_table(paths["errors"], np.column_stack([fl.imu.t, np.asarray(e["gyro_bias"]) * R2DH,
                                                  np.asarray(e["accel_bias"]) * 1e5]), "%.6f" + " %.9f" * 6, hdr)
    write_table(paths["zupt"], fl.zupt.reshape(-1, 2), "%.6f %.6f", "zero-velocity intervals: start_sow end_sow")
    write_config(paths["config"], flight_config(fl, out, paths["imu"].name, paths["gnss"].name))
    if not quiet:
        dt = time.perf_counter() - t_start
        print(f"simulated {fl.meta['profile']} ({fl.meta['grade']}, seed {seed}): {len(fl.imu)} IMU samples "
              f"at {fl.meta['imu_rate']:g} Hz, {len(fl.gnss)} GNSS fixes, {len(fl.zupt)} standstills, "
              f"{fl.imu.t[-1] - fl.imu.t0:.1f} s, in {dt:.1f} s")
        for k in ("imu", "gnss", "truth", "errors", "zupt", "config"):
            print(f"  {k:7s} -> {paths[k]}")
    res = {k: v for k, v in paths.items()}
    res["flight"] = fl
    return res
