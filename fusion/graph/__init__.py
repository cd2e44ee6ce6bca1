"""GTSAM factor graph on the rotating Earth: preintegration, factors, smoothers.

Navigation frame ECEF (memo fig. 9). :func:`estimate` (the estimator entry:
``(flight, init, config, options, estimator)``, also :func:`solve`) runs batch
Levenberg-Marquardt, iSAM2 or an incremental fixed-lag smoother over a
:class:`~fusion.types.Flight` from an :class:`~fusion.types.InitialState` and returns a
full-rate :class:`~fusion.types.Trajectory`; :func:`solve_graph` is the
``(flight, config, options, estimator)`` form under it. See :mod:`.smoother`, :mod:`.preintegration`
and :mod:`.factors`.
"""
from fusion.graph.preintegration import ImuModel, Preintegrator, build_stream, keyframe_times
from fusion.graph.smoother import ESTIMATORS, GraphOptions, GraphProblem, KeyframeStates, solve_graph
from fusion.graph.run import estimate, solve

__all__ = ["estimate", "solve", "solve_graph", "GraphOptions", "GraphProblem", "KeyframeStates", "ESTIMATORS", "ImuModel", "Preintegrator",
           "build_stream", "keyframe_times"]
