"""Bottom track's measurement noise from the instrument that wrote the log.

Two sources, in this order:

- **its own error velocity** (``e_bt``): for a four-beam Janus solution RDI scales
  the error velocity so that its variance equals that of each horizontal
  component when the beams' errors are independent (RDI, "ADCP Coordinate
  Transformation", error velocity), so the spread of ``e_bt`` is the ensemble's
  horizontal noise, averaging over the ensemble's pings included. Judged robustly
  (1.4826 MAD) on the four-beam solutions among the readings the caller gives
  (``stack.prepare``: the first readings, the ping interval's, ``ping.first_readings``,
  so a live stream knows it as soon as they have come and replay of the whole log
  finds the same);
- **the manufacturer's single-ping figure**: the Workhorse Navigator table of the
  thesis (app. F.2: standard deviation at 1, 3 and 5 m/s for the 300, 600 and
  1200 kHz heads, specified at half the maximum altitude) at the log's speed,
  divided by the square root of the bottom pings per ensemble (BP). It is also
  the floor under the error-velocity figure (a quantised error velocity of 0 is
  not a noiseless instrument).

Logs with neither (the TOGSNAV string) keep the configured R. Pure: arrays in,
a figure and its reason out."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: speeds (m/s) of the Workhorse Navigator table (thesis app. F.2)
WHN_SPEEDS = (1.0, 3.0, 5.0)
#: frequency (kHz) -> single-ping horizontal standard deviation (m/s) at ``WHN_SPEEDS``
WHN_SINGLE_PING = {300: (0.003, 0.006, 0.008), 600: (0.003, 0.005, 0.006), 1200: (0.003, 0.004, 0.005)}
MIN_READINGS = 10  # fewer four-beam solutions: no figure from the error velocity
MAD_TO_SIGMA = 1.4826  # a normal variable's standard deviation per median absolute deviation


class BtNoise(NamedTuple):
    sigma: float  # m/s per horizontal component; NaN: no figure (the configured R stays)
    source: str  # "error velocity", "published", or "" (none)
    readings: int  # error velocities it was judged on
    why: str  # one line for ``replay`` and the report


def published_bt_sigma(freq_khz, speed: float, pings=1) -> float:
    """The single-ping figure of the table column nearest ``freq_khz`` (in octaves),
    linear in speed between the table's speeds and held beyond them, divided by
    sqrt(pings) for an ensemble of ``pings`` bottom pings; NaN without a frequency."""
    if not freq_khz or not np.isfinite(freq_khz) or freq_khz <= 0:
        return float("nan")
    col = min(WHN_SINGLE_PING, key=lambda f: abs(np.log2(f / float(freq_khz))))
    s = float(np.interp(speed if np.isfinite(speed) else WHN_SPEEDS[0], WHN_SPEEDS, WHN_SINGLE_PING[col]))
    return s / np.sqrt(max(int(pings or 1), 1))


def error_velocity_sigma(e: np.ndarray) -> tuple[float, int]:
    """(1.4826 MAD of the finite error velocities, how many); NaN with fewer than
    ``MIN_READINGS``."""
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    if len(e) < MIN_READINGS:
        return float("nan"), int(len(e))
    return float(MAD_TO_SIGMA * np.median(np.abs(e - np.median(e)))), int(len(e))


def bt_noise(e: np.ndarray, u: np.ndarray, v: np.ndarray, freq_khz=None, pings=None) -> BtNoise:
    """Bottom track's noise of one log: ``e``, ``u``, ``v`` its error and horizontal
    velocities over the readings it is judged on (NaN where not measured);
    ``freq_khz`` and ``pings`` from the PD0 fixed leader and bottom-track block
    (None: not known)."""
    e = np.asarray(e, float)
    sp = np.hypot(np.asarray(u, float), np.asarray(v, float))
    sp = sp[np.isfinite(sp)]
    speed = float(np.median(sp)) if len(sp) else float("nan")
    pub = published_bt_sigma(freq_khz, speed, pings)
    pub_why = (f"{freq_khz:g} kHz at {max(speed, WHN_SPEEDS[0]) if np.isfinite(speed) else WHN_SPEEDS[0]:.1f} m/s, "
               f"{int(pings or 1)} ping(s) per ensemble") if np.isfinite(pub) else ""
    sig, n = error_velocity_sigma(e)
    if np.isfinite(sig):
        floor = pub if np.isfinite(pub) else 0.0
        why = f"error velocity of {n} four-beam solutions among the first readings"
        if floor > sig:
            why += f", below the published figure ({pub_why}), which is used"
        return BtNoise(max(sig, floor), "error velocity", n, why)
    if np.isfinite(pub):
        return BtNoise(pub, "published", n, f"published single-ping figure ({pub_why})")
    return BtNoise(float("nan"), "", n, "no error velocity or instrument frequency: the configured R")


def accelerometer_sigma(f: np.ndarray) -> float:
    """The accelerometers' white noise per sample (m/s^2) from their own readings
    f (n, k), NaN where not measured: 1.4826 MAD of successive differences over
    root 2, the largest axis (the vehicle's own acceleration changes little from
    one sample to the next, the noise fully); NaN with fewer than 10 differences."""
    d = np.diff(np.asarray(f, float), axis=0)
    out = []
    for j in range(d.shape[1] if d.ndim == 2 else 0):
        dj = d[np.isfinite(d[:, j]), j]
        if len(dj) >= 10:
            out.append(MAD_TO_SIGMA * float(np.median(np.abs(dj - np.median(dj)))) / np.sqrt(2.0))
    return max(out) if out else float("nan")
