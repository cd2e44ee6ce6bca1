"""GTSAM factor graph on the rotating Earth: preintegration, factors, smoothers.

Navigation frame ECEF (memo fig. 9). :func:`smooth` runs batch Levenberg-Marquardt,
iSAM2 or an incremental fixed-lag smoother over a :class:`~fusion.types.Flight` and
returns a full-rate :class:`~fusion.types.Trajectory`; see :mod:`.smoother`,
:mod:`.preintegration` and :mod:`.factors`.
"""
from fusion.graph.preintegration import ImuModel, Preintegrator, build_stream, keyframe_times
from fusion.graph.smoother import ESTIMATORS, GraphOptions, GraphProblem, KeyframeStates, smooth

__all__ = ["smooth", "GraphOptions", "GraphProblem", "KeyframeStates", "ESTIMATORS", "ImuModel", "Preintegrator",
           "build_stream", "keyframe_times"]
