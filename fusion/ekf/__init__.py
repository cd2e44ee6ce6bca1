"""Reference error-state Kalman filter (memo appendix A), RTS smoother and CLI plumbing.

* :func:`run_ekf` — closed-loop 21-state EKF (ECEF errors: position, velocity, attitude;
  gyro/accel bias and scale factor as Gauss-Markov; 24 states with the optional GNSS
  lever arm, ``EkfOptions.estimate_lever``), numba loop over every IMU sample with
  the strapdown kernel of :mod:`fusion.strapdown`; GNSS position/velocity with lever arm
  at the exact epoch, height, zero-velocity / zero-angular-rate updates, chi-square gating.
* :func:`rts_smooth` — RTS over the stored forward pass (:mod:`fusion.ekf.rts`).
* :func:`estimate` — the estimator entry ``(flight, init, config, smooth)`` on a prepared flight.
* :func:`run_filter` — ``fusion filter CONFIG.yaml --out OUT.nav [--smooth]`` (a thin wrapper of
  :func:`fusion.pipeline.run`).
"""
from fusion.ekf.filter import (EkfOptions, EkfResult, InitialState, Measurements, chi2_quantile,
                               detect_standstill, initial_covariance, outage_keep, run_ekf)
from fusion.ekf.rts import SmoothedResult, rts_smooth
from fusion.ekf.run import estimate, run_filter


def __getattr__(name):
    if name == "std_path":                      # its home is fusion.io.navfile
        from fusion.io.navfile import std_path
        return std_path
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["estimate", "EkfOptions", "EkfResult", "InitialState", "Measurements", "SmoothedResult", "chi2_quantile",
           "detect_standstill", "initial_covariance", "outage_keep", "run_ekf", "run_filter", "rts_smooth",
           "std_path"]
