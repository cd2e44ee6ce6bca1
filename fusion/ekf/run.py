"""``fusion filter CONFIG.yaml --out OUT.nav [--smooth]``: the EKF from a KF-GINS config.

A thin wrapper of :func:`fusion.pipeline.run` (``"filter"`` / ``"filter_rts"``), kept for
existing callers; the pipeline reads, prepares, estimates and writes.

Outputs
-------
``OUT.nav``
    the trajectory at IMU rate (RTS-smoothed with ``smooth``), KF-GINS ``.nav`` format.
``OUT_std.txt`` (next to it, ``OUT`` without its suffix; :mod:`fusion.io.navfile`)
    one line per covariance step (forward; at most ``std_rate`` [Hz], default 10) or
    smoother node (smoothed): NED std, sensor-error estimates and their std, and a last
    comment line with the accepted / rejected measurement counts.

Optional ``ekf:`` section in the YAML: any :class:`~fusion.ekf.filter.EkfOptions` field
(e.g. ``zupt: false``, ``cov_every: 20``, ``gate_prob: 0``, ``estimate_lever: true`` with
``lever_std: 0.3``: the config's ``antlever`` is then the initial lever-arm estimate).
"""
from __future__ import annotations



def __getattr__(name):
    """``std_path`` / ``write_std`` re-exported from :mod:`fusion.io.navfile` (their home;
    deferred so that the estimators import nothing from ``io``)."""
    if name in ("std_path", "write_std"):
        from fusion.io import navfile
        return getattr(navfile, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_filter(config_path, out_path, smooth: bool = False, quiet: bool = False, std_rate: float = 10.0,
               overrides: dict | None = None, grade: str | None = None):
    """Run the EKF (and optionally the RTS smoother) on a config or a log and write
    ``out_path`` (.nav at IMU rate) with its ``_std.txt`` (thin wrapper of
    :func:`fusion.pipeline.run`; see the module docstring).

    Returns the forward :class:`~fusion.ekf.filter.EkfResult` (with ``.smoothed`` set to
    the :class:`~fusion.ekf.rts.SmoothedResult` when ``smooth``).
    """
    from fusion.pipeline import run          # deferred: the pipeline sits above the estimators
    traj = run(config_path, "filter_rts" if smooth else "filter", out_path, grade=grade, overrides=overrides,
               quiet=quiet, std_rate=std_rate)
    return traj.meta["ekf_result"]
