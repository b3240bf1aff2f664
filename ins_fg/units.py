"""Unit conversion constants, named once.

Multiply a value in the named unit by the constant to get SI (rad, m, s, m/s, m/s^2):
``bias_radps = bias_degph * DEG_PER_H``. Divide to go back.
"""
from __future__ import annotations

import math

DEG: float = math.pi / 180.0
"""One degree in radians."""
ARCSEC: float = DEG / 3600.0
"""One arc second in radians."""
ARCMIN: float = DEG / 60.0
"""One arc minute in radians."""
HOUR: float = 3600.0
"""One hour in seconds."""
MINUTE: float = 60.0
"""One minute in seconds."""
DAY: float = 86400.0
"""One (solar) day in seconds."""
DEG_PER_H: float = DEG / HOUR
"""One degree per hour in rad/s."""
DEG_PER_RTH: float = DEG / 60.0
"""One degree per root hour (angle random walk) in rad/sqrt(s): 1 deg/sqrt(h) = (pi/180)/60 rad/sqrt(s)."""
DEG_PER_H_RTH: float = DEG_PER_H / 60.0
"""One deg/h per root hour (rate random walk) in rad/s/sqrt(s)."""
G0: float = 9.80665
"""Standard gravity, m/s^2; the unit of 'g' and of micro-g."""
MICRO_G: float = 1e-6 * G0
"""One micro-g in m/s^2."""
UG_PER_RTHZ: float = MICRO_G
"""One micro-g per root hertz (velocity random walk) in m/s/sqrt(s)."""
PPM: float = 1e-6
"""One part per million, dimensionless."""
NMI: float = 1852.0
"""One international nautical mile in metres."""
KNOT: float = NMI / HOUR
"""One knot in m/s."""
NS_PER_S: int = 1_000_000_000
"""Nanoseconds per second (integer)."""
