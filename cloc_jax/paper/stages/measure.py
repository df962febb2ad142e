"""Small measurements the stages share: band metrics of a DF, crossings and minima of curves."""

from __future__ import annotations

import numpy as np

__all__ = ["band_metrics", "crossings", "local_minima", "db"]


def band_metrics(response, omega):
    """The tuner's band metrics of a DF: least-squares phase slope against log10(omega)
    (rad/decade), largest distance from that line (deg), gain spread (dB)."""
    ph = np.unwrap(np.angle(np.asarray(response)))
    x = np.log10(np.asarray(omega))
    slope, icpt = np.polyfit(x, ph, 1)  # phase ~ slope log10(omega) + icpt
    g = 20 * np.log10(np.abs(np.asarray(response)))
    return dict(slope=float(slope), phase_residual_deg=float(np.degrees(np.max(np.abs(ph - (slope * x + icpt))))),
                gain_spread_db=float(g.max() - g.min()))


def crossings(x, y, level=0.0):
    """x (log-interpolated) where y - level changes sign."""
    d = np.asarray(y) - level
    idx = np.nonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0)[0]
    out = []
    for i in idx:
        lx0, lx1 = np.log10(x[i]), np.log10(x[i + 1])
        out.append(float(10 ** (lx0 + (lx1 - lx0) * d[i] / (d[i] - d[i + 1]))))
    return out


def local_minima(x, y):
    """x at the strict interior local minima of y."""
    y = np.asarray(y)
    i = np.nonzero((y[1:-1] < y[:-2]) & (y[1:-1] < y[2:]))[0] + 1
    return [float(x[k]) for k in i]


def db(h):
    """Gain in dB."""
    return 20 * np.log10(np.abs(h))
