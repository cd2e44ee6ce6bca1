"""The exact simulator: trajectories -> exact truth, IMU increments, GNSS, standstills.

* :mod:`.segments` -- vehicle profiles from smooth segments (speed, heading through the
  yaw rate, flight-path angle, angle of attack, coordinated bank); the ``flight`` and
  ``car`` profiles;
* :mod:`.kinematics` -- exact ECEF kinematics of a profile (position ODE of memo E4,
  analytic velocity, acceleration, attitude and body rate), or given directly in ECEF
  (:func:`polar_crossing`);
* :mod:`.imu` -- gyro ``w_ib_b`` and specific force ``f_b = R_be (a_e + 2 w_ie x v_e - g_e)``
  (memo eq. 4) and their increments by Gauss-Legendre quadrature;
* :mod:`.gnss` -- antenna fixes with lever arm, noise, outages, glitches; standstills;
* :mod:`.dataset` -- :func:`simulate` -> :class:`~fusion.types.Flight` and
  :func:`write_dataset`, the ``fusion simulate`` command.
"""
from fusion.simulate.dataset import flight_config, make_kinematics, simulate, write_dataset
from fusion.simulate.gnss import antenna, gnss_epochs, gnss_fixes, standstill
from fusion.simulate.imu import exact_imu, exact_increments, gravity_e, imu_truth, truth_trajectory
from fusion.simulate.kinematics import EcefKinematics, Kinematics, KinState, NedKinematics, polar_crossing
from fusion.simulate.segments import PROFILES, Channel, Profile, ProfileBuilder, car_profile, flight_profile

__all__ = ["simulate", "write_dataset", "flight_config", "make_kinematics", "antenna", "gnss_epochs",
           "gnss_fixes", "standstill", "exact_imu", "exact_increments", "gravity_e", "imu_truth",
           "truth_trajectory", "EcefKinematics", "Kinematics", "KinState", "NedKinematics", "polar_crossing",
           "PROFILES", "Channel", "Profile", "ProfileBuilder", "car_profile", "flight_profile"]
