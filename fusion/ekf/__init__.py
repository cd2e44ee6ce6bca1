"""Reference error-state Kalman filter (memo appendix A), RTS smoother and CLI plumbing.

* :func:`run_ekf` — closed-loop 21-state EKF (ECEF errors: position, velocity, attitude;
  gyro/accel bias and scale factor as Gauss-Markov; 24 states with the optional GNSS
  lever arm, ``EkfOptions.estimate_lever``), numba loop over every IMU sample with
  the strapdown kernel of :mod:`fusion.strapdown`; GNSS position/velocity with lever arm
  at the exact epoch, height, zero-velocity / zero-angular-rate updates, chi-square gating.
* :func:`rts_smooth` — RTS over the stored forward pass (:mod:`fusion.ekf.rts`).
* :func:`estimate` — the estimator entry ``(flight, init, config, smooth)`` on a prepared flight.
* :func:`transfer_alignment` — velocity matching against a reference navigator (:mod:`fusion.ekf.transfer`).

``fusion filter CONFIG.yaml --out OUT.nav [--smooth]`` is :func:`fusion.pipeline.run`
(:func:`fusion.pipeline.run_filter`); this package imports nothing from the pipeline or ``io``.
"""
from fusion.ekf.filter import (EkfOptions, EkfResult, InitialState, Measurements, chi2_quantile,
                               detect_standstill, initial_covariance, outage_keep, run_ekf)
from fusion.ekf.rts import SmoothedResult, rts_smooth
from fusion.ekf.run import estimate
from fusion.ekf.transfer import transfer_alignment



__all__ = ["estimate", "EkfOptions", "EkfResult", "InitialState", "Measurements", "SmoothedResult", "chi2_quantile",
           "detect_standstill", "initial_covariance", "outage_keep", "run_ekf", "rts_smooth", "transfer_alignment"]
