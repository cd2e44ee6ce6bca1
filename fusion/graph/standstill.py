"""Deprecated location: standstill detection lives in :mod:`fusion.standstill` (one module
for every estimator). Re-exported here for a short while so old imports keep working."""
from fusion.standstill import (StandstillOptions, confirm_by_gnss, flags_to_intervals, gnss_speed,  # noqa: F401
                               standstill_intervals, thresholds, trim_intervals)
