"""The paper's figures of merit for one closed-loop run (Section 5, Figs. 4-7).

- maximum tracking error |e_x|, |e_y| over 0-4 s (the circle), in % of the path radius;
- residual vibration: half the peak-to-peak of each fictitious-joint angle over 4-6 s and
  5-6 s (after the path ends), in mrad.
"""

from __future__ import annotations

import numpy as np

#: the paper's approximate figures (Section 5.2-5.3), max |e_x| and |e_y| in % of radius
PAPER_TRACKING = {
    "collocated": (15.0, 29.0),
    "collocated-static": (1.0, 4.0),
    "composite": (2.0, 2.0),
    "adaptive": (2.0, 2.0),
}


def tracking_error_percent(t, p, pd, radius, start=0.0, stop=4.0) -> tuple[float, float]:
    """(max |e_x|, max |e_y|) in % of radius over [start, stop]."""
    window = (t >= start - 1e-9) & (t <= stop + 1e-9)
    error = np.abs(np.asarray(pd)[window, :2] - np.asarray(p)[window, :2])
    if not error.size:
        return float("nan"), float("nan")
    worst = 100.0 * error.max(axis=0) / radius
    return float(worst[0]), float(worst[1])


def oscillation_mrad(t, eps, start, stop=np.inf) -> float:
    """Half peak-to-peak (mrad) of the fictitious-joint angle over [start, stop], worst joint."""
    window = (t >= start - 1e-9) & (t <= stop + 1e-9)
    values = np.asarray(eps).reshape(len(t), -1)[window]
    if not values.size:
        return float("nan")
    return float(1000.0 * 0.5 * (values.max(axis=0) - values.min(axis=0)).max())


def paper_metrics(t, p, pd, eps, radius) -> dict[str, float]:
    """All the figures the paper discusses, as one flat dict."""
    ex, ey = tracking_error_percent(t, p, pd, radius)
    return {
        "max_ex_percent": ex,
        "max_ey_percent": ey,
        "oscillation_4_6_mrad": oscillation_mrad(t, eps, 4.0, 6.0),
        "oscillation_5_6_mrad": oscillation_mrad(t, eps, 5.0, 6.0),
    }
