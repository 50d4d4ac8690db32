"""Thruster configuration (3.31) and thruster maps (3.29)."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit
from dpreplay.model.params import ThrusterParams

SINE, TABLE = 0, 1  # map kinds as the compiled kernels take them


def configuration_matrix(tp: ThrusterParams) -> np.ndarray:
    """T of eq. 3.31 (6 x r): column i is thruster i's force direction d and its
    moment about CO, r x d (Fossen 2011, eq. 11.4), in the order of the vehicle
    file's units; or the matrix the file gives as it is."""
    if tp.matrix:
        return np.array(tp.matrix, dtype=float)
    cols = []
    for u in tp.units:
        d = np.asarray(u.direction, float)
        d = d / np.linalg.norm(d)
        cols.append(np.concatenate([d, np.cross(np.asarray(u.position, float), d)]))
    return np.array(cols, dtype=float).T


def thruster_names(tp: ThrusterParams) -> list[str]:
    """The thrusters' names, in allocation order (Merlin: 1 .. 8, as the PLC numbers them)."""
    return [u.name for u in tp.units]


def limits(tp: ThrusterParams) -> np.ndarray:
    """Each thruster's largest thrust (N): its own, else the vehicle's tau_max."""
    return np.array([u.tau_max if u.tau_max > 0 else tp.tau_max for u in tp.units], dtype=float)


def signal_names(tp: ThrusterParams, kind: str) -> list[str]:
    """The columns of each thruster's force (``thrust``), map output (``freq``) or
    saturation flag (``sat``): <kind>_<name>, in replay's control stream and in a
    PLC trace alike (a rig file maps the PLC's own column names to these)."""
    return [f"{kind}_{u.name}" for u in tp.units]


@njit(cache=True, inline="always")
def map_freq(F, kind, a, b, tab_F, tab_f):
    """The thruster map of one command: frequency (Hz) for a thrust F (N), odd in F;
    eq. 3.29 (``kind`` SINE) or the monotone table (TABLE). The allocation's kernel
    and ``freq_from_thrust`` both call it."""
    if kind == SINE:
        return a * np.sin(b * F)  # eq. 3.29
    return np.sign(F) * np.interp(abs(F), tab_F, tab_f)


@njit(cache=True)
def _map_freq_array(F, kind, a, b, tab_F, tab_f):
    out = np.empty(F.shape[0])
    for i in range(F.shape[0]):
        out[i] = map_freq(F[i], kind, a, b, tab_F, tab_f)
    return out


def _one_map(p) -> tuple:
    """(kind, a, b, table thrust, table frequency) of a map holder (the vehicle's thrusters or a unit)."""
    table = p.map == "table"
    return (TABLE if table else SINE, float(p.map_a), float(p.map_b),
            np.array(p.table_thrust if table else (0.0, 1.0), float), np.array(p.table_freq if table else (0.0, 1.0), float))


def unit_map(tp: ThrusterParams, i: int) -> tuple:
    """Thruster i's map: its own when its entry gives one, else the vehicle's."""
    u = tp.units[i]
    return _one_map(u if u.map else tp)


def map_args(tp: ThrusterParams) -> tuple:
    """Each thruster's map as ``allocate_step`` takes them: kinds, a, b (r,), the
    tables padded to one width (r, m) and their lengths (r,)."""
    maps = [unit_map(tp, i) for i in range(len(tp.units))]
    m = max(len(x[3]) for x in maps)
    tab_F, tab_f = np.zeros((len(maps), m)), np.zeros((len(maps), m))
    for i, x in enumerate(maps):
        tab_F[i, :len(x[3])], tab_f[i, :len(x[4])] = x[3], x[4]
    return (np.array([x[0] for x in maps], np.int64), np.array([x[1] for x in maps]), np.array([x[2] for x in maps]),
            tab_F, tab_f, np.array([len(x[3]) for x in maps], np.int64))


def freq_from_thrust(F, tp: ThrusterParams, unit: int | None = None):
    """Frequency (Hz) for a thrust (N) by the vehicle's map (or thruster ``unit``'s),
    clipped to the vehicle's tau_max (or the unit's limit) (``map_freq``)."""
    lim = tp.tau_max if unit is None else limits(tp)[unit]
    F = np.clip(np.asarray(F, float), -lim, lim)
    args = _one_map(tp) if unit is None else unit_map(tp, unit)
    return _map_freq_array(F.ravel(), *args).reshape(F.shape)


def freq_per_thruster(U, tp: ThrusterParams) -> np.ndarray:
    """The frequencies of thrust commands U (..., r), each by its own thruster's map."""
    U = np.asarray(U, float)
    return np.stack([freq_from_thrust(U[..., i], tp, i) for i in range(U.shape[-1])], axis=-1)


def thrust_from_freq(f, tp: ThrusterParams):
    """Inverse map: thrust (N) a frequency (Hz) gives."""
    f = np.asarray(f, float)
    if tp.map == "table":
        return np.sign(f) * np.interp(np.abs(f), tp.table_freq, tp.table_thrust)
    return np.arcsin(np.clip(f / tp.map_a, -1.0, 1.0)) / tp.map_b
