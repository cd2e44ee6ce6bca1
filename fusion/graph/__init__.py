"""GTSAM factor graph on the rotating Earth: preintegration, factors, smoothers."""
