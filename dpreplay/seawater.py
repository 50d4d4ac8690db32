"""Seawater pressure to depth, UNESCO 1983 (Fofonoff & Millard, UNESCO technical
papers in marine science 44, "Algorithms for computation of fundamental
properties of seawater", section 6), and the speed of sound as RDI instruments
compute it (Medwin 1975). Pure functions, numpy in and out."""

from __future__ import annotations

import numpy as np


def gravity(latitude_deg, pressure_dbar=0.0):
    """Gravity variation with latitude and pressure (UNESCO 1983, eq. 6.2 with the
    mean vertical gradient 2.184e-6 /m times 0.5 m/dbar)."""
    x = np.sin(np.deg2rad(latitude_deg)) ** 2
    return 9.780318 * (1.0 + (5.2788e-3 + 2.36e-5 * x) * x) + 1.092e-6 * np.asarray(pressure_dbar)


def depth_from_pressure(pressure_dbar, latitude_deg):
    """Depth in metres of seawater (S=35, T=0 standard ocean) for pressure in dbar.
    Check value: 9712.653 m at 10000 dbar, latitude 30 deg (UNESCO 1983, p. 28)."""
    p = np.asarray(pressure_dbar, dtype=float)
    num = (((-1.82e-15 * p + 2.279e-10) * p - 2.2512e-5) * p + 9.72659) * p
    return num / gravity(latitude_deg, p)


def pressure_from_depth(depth_m, latitude_deg, iterations: int = 4):
    """Inverse of ``depth_from_pressure`` by Newton iteration (for simulation)."""
    z = np.asarray(depth_m, dtype=float)
    p = z * 1.0
    for _ in range(iterations):
        eps = 1e-3
        f = depth_from_pressure(p, latitude_deg) - z
        df = (depth_from_pressure(p + eps, latitude_deg) - depth_from_pressure(p - eps, latitude_deg)) / (2 * eps)
        p = p - f / df
    return p


def sound_speed_medwin(temperature_c, salinity_ppt, depth_m=0.0):
    """Speed of sound in m/s, Medwin (1975), "Speed of sound in water: a simple
    equation for realistic parameters", JASA 58(6): the formula RDI's firmware
    uses when EZ says it computes the sound speed (c = 1449.2 + 4.6 T - 0.055 T^2
    + 0.00029 T^3 + (1.34 - 0.01 T)(S - 35) + 0.016 z). Check value: 1489.99 m/s
    at 10 degC, 35 ppt, the surface."""
    T = np.asarray(temperature_c, dtype=float)
    S = np.asarray(salinity_ppt, dtype=float)
    return (1449.2 + 4.6 * T - 0.055 * T ** 2 + 0.00029 * T ** 3 + (1.34 - 0.01 * T) * (S - 35.0)
            + 0.016 * np.asarray(depth_m, dtype=float))
