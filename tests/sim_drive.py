"""A short simulated drive that moves from its 10th second (the profiles of fusion.simulate
sit still for their first minute): acceleration to 15 and 25 m/s, turns of 90, -150 deg and
an S-turn, 73.5 s in all."""
import numpy as np

from fusion.simulate.segments import ProfileBuilder

D2R = np.pi / 180


def moving_profile():
    b = ProfileBuilder(35.685 * D2R, -117.692 * D2R, 696.0, 30.0 * D2R, roll_gain=0.0, name="car")
    b.hold(10.0).speed_to(15.0, 6.0).hold(3.0).turn(90 * D2R, 15 * D2R, tau=2.0).hold(5.0)
    b.speed_to(25.0, 5.0).turn(-150 * D2R, 12 * D2R, tau=2.0).hold(5.0).s_turn(60 * D2R, 15 * D2R, tau=2.0).hold(3.0)
    return b.profile()
