"""The estimator's second-order low-pass filter F, one channel at a time, over a backend.

    F(z) = g / (1 - a z^-1)^2,   y_k = 2a y_{k-1} - a^2 y_{k-2} + g x_k,

with a = exp(-w_f T) (``reference.controllers.physical.estimator.SecondOrderFilter``, whose
g = (1 - a)^2 gives a unit DC gain). Here g may also carry a constant factor of the channel
(the estimator folds its row weight and parameter scale into it: F[c x] = c F[x]), so one
product per channel does both. The state of a channel is its last two outputs; one push is one
``lincomb`` of three products, rounded once into the channel's format.
"""

from __future__ import annotations

import math


def filter_pole(rate: float, period: float) -> float:
    """a = exp(-w_f T)."""
    return math.exp(-rate * period)


def recursion_coefficients(pole: float) -> tuple[float, float]:
    """(2a, -a^2): the weights of y_{k-1} and y_{k-2}."""
    return 2.0 * pole, -pole * pole


def push(backend, site: str, last, before, f_out, value, f_value, gain, f_gain,
         two_pole, minus_pole_squared, f_coefficient):
    """y_k = 2a y_{k-1} - a^2 y_{k-2} + gain x_k, in ``site``'s format (the state's too)."""
    return backend.lincomb(site, [(last, f_out, two_pole, f_coefficient),
                                  (before, f_out, minus_pole_squared, f_coefficient),
                                  (value, f_value, gain, f_gain)])
