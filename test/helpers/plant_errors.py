"""Test helper (not a test module): the simulated plant's systematic errors that several tests share."""

from __future__ import annotations

import math

from tentacle_core.sim.plant import Fabrication

#: the turn's errors: a weaker remanence, a stiffer silicone, a twist, a coil that gives 95 % of the
#: field, longer cores, and the fabrication spread (1 deg of angle, 0.43 mm of core length)
TURN_ERRORS = Fabrication(
    remanence_scale=0.78,
    modulus_scale=1.1,
    twist_rad=math.radians(15.0),
    field_gain=0.95,
    angle_sigma_rad=math.radians(1.0),
    segment_length_mean_m=0.0074,
    segment_length_sigma_m=0.00043,
)
