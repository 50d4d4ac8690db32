"""Each filter declared once, by name: its states, measurements and their groups,
inputs and noise terms (with units, defaults and fit groups).

Everything else is derived from these declarations: the default parameters
(``params.py``), the packed arrays the compiled kernels take, the column names
of the estimates and innovations streams, the config keys
(``[estimators.horizontal.q] N = ...``), and the tuner's fit specification
(``tune/ekf.py``). Nothing outside this module knows a state by its index."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri, erfc  # scipy.special, not scipy.stats: a second less at start-up


@dataclass(frozen=True)
class State:
    name: str  # thesis notation (``N``, ``u_s``, ...); the estimate column is ``<name>_hat``
    unit: str
    description: str


@dataclass(frozen=True)
class Group:
    """Measurements updated together, gated together (one chi-square test) and
    re-admitted together with a reset of the ``resets`` states."""

    name: str
    measurements: tuple
    resets: tuple  # states reset when the group is re-admitted after a long rejection
    gate_sigma: float  # default gate (PX4 EKF2 *_GATE style: standard deviations)
    readmit_s: float  # default: rejected this long without a break -> re-admitted with a reset
    nis_name: str  # column suffix of the NIS stream (nis_<nis_name>)
    decorrelate: tuple = ()  # states cut loose from the others at that reset (no jump through old correlations)
    releases: tuple = ()  # states set back to their initial variance at that reset (the filter sets their value)
    # accepted updates over which the measurement noise is matched to the innovations (0: R as
    # configured); the configured R is the floor (``ekf._adapt_r``)
    r_window: float = 0.0


@dataclass(frozen=True)
class FitGroup:
    """Noise terms the tuner fits with one shared value (u and v alike)."""

    name: str  # fragment / report key, e.g. q_velocity
    kind: str  # "q" or "r"
    members: tuple  # state names (q) or measurement names (r)


@dataclass(frozen=True)
class FilterDecl:
    name: str
    states: tuple  # of State
    measurements: tuple  # of (name, unit)
    groups: tuple  # of Group
    inputs: tuple  # signal names the filter takes
    fit_groups: tuple  # of FitGroup
    q_unit: dict  # state -> unit of its spectral density
    kept_on_gap: tuple = ()  # states carried across a long hole in the log (the rest restart)

    # ------------------------------------------------------------ derived
    @property
    def state_names(self) -> tuple:
        return tuple(s.name for s in self.states)

    @property
    def meas_names(self) -> tuple:
        return tuple(m for m, _ in self.measurements)

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nz(self) -> int:
        return len(self.measurements)

    def columns(self) -> tuple:
        """Estimate columns, in state order."""
        return tuple(f"{s}_hat" for s in self.state_names)

    def state_index(self, name: str) -> int:
        return self.state_names.index(name)

    def meas_index(self, name: str) -> int:
        return self.meas_names.index(name)

    def group_rows(self) -> np.ndarray:
        """(n_groups, 2): first measurement row and count of every group."""
        out = []
        for g in self.groups:
            idx = [self.meas_index(m) for m in g.measurements]
            assert idx == list(range(idx[0], idx[0] + len(idx))), "a group's measurements must be adjacent"
            out.append((idx[0], len(idx)))
        return np.array(out, dtype=np.int64)

    def reset_mask(self) -> np.ndarray:
        """(n_groups, nx) bool: the states each group's re-admission resets."""
        m = np.zeros((len(self.groups), self.nx), dtype=np.bool_)
        for i, g in enumerate(self.groups):
            for s in g.resets:
                m[i, self.state_index(s)] = True
        return m

    def _mask(self, attr) -> np.ndarray:
        m = np.zeros((len(self.groups), self.nx), dtype=np.bool_)
        for i, g in enumerate(self.groups):
            for s in getattr(g, attr):
                m[i, self.state_index(s)] = True
        return m

    def decorrelate_mask(self) -> np.ndarray:
        return self._mask("decorrelate")

    def release_mask(self) -> np.ndarray:
        return self._mask("releases")

    def kept_mask(self) -> np.ndarray:
        return np.array([s in self.kept_on_gap for s in self.state_names], dtype=np.bool_)

    def pack(self, values: dict, kind: str) -> np.ndarray:
        """A name -> value mapping as the kernels' array (states for q/P0, measurements for r)."""
        names = self.state_names if kind in ("q", "P0") else self.meas_names
        missing = [n for n in names if n not in values]
        if missing:
            raise KeyError(f"{self.name}.{kind}: no value for {', '.join(missing)}")
        return np.array([float(values[n]) for n in names], dtype=float)

    def gate_thresholds(self, sigma: dict) -> np.ndarray:
        """Chi-square thresholds of the groups: the NIS a Gaussian exceeds with the
        two-sided tail probability of ``sigma`` standard deviations in 1-D, at the
        group's degrees of freedom (5 sigma, 2 dof -> 28.7). A gate of 0 or
        less switches the test off (every update applied)."""
        out = []
        for g in self.groups:
            s = float(sigma[g.name])
            if not s > 0 or not np.isfinite(s):
                out.append(np.inf)
                continue
            p = float(erfc(s / np.sqrt(2.0)))  # two-sided Gaussian tail beyond s sigma
            out.append(chi2_isf(p, len(g.measurements)))
        return np.array(out)


HORIZONTAL = FilterDecl(
    name="horizontal",
    states=(
        State("N", "m", "north position"),
        State("u_s", "m/s", "surge velocity over ground (body-seabed frame)"),
        State("E", "m", "east position"),
        State("v_s", "m/s", "sway velocity over ground (body-seabed frame)"),
        State("N_c", "m/s", "ocean current, north"),
        State("E_c", "m/s", "ocean current, east"),
        State("b_X", "N", "bias force, surge"),
        State("b_Y", "N", "bias force, sway"),
    ),
    measurements=(("u_bt", "m/s"), ("v_bt", "m/s"), ("u_wt", "m/s"), ("v_wt", "m/s")),
    groups=(
        # bottom track is the reference the filter must never do worse than: a wide gate against
        # outliers, and a change that persists for a quarter of a second (and two pings) is a real one
        # (a tether pull, a grip): the accuracy table of docs/estimators.md
        Group("bottom_track", ("u_bt", "v_bt"), ("u_s", "v_s"), 10.0, 0.25, "bt", ("N", "E"), ("b_X", "b_Y")),
        # water track's noise depends on the layer, the scatterers and the vehicle's own wake: matched
        Group("water_track", ("u_wt", "v_wt"), ("N_c", "E_c"), 5.0, 60.0, "wt", r_window=100.0),
    ),
    inputs=("psi", "tau_X", "tau_Y"),
    fit_groups=(
        FitGroup("q_position", "q", ("N", "E")),
        FitGroup("q_velocity", "q", ("u_s", "v_s")),
        FitGroup("q_current", "q", ("N_c", "E_c")),
        FitGroup("q_bias", "q", ("b_X", "b_Y")),
        FitGroup("r_bottom_track", "r", ("u_bt", "v_bt")),
        FitGroup("r_water_track", "r", ("u_wt", "v_wt")),
    ),
    q_unit={"N": "m^2/s", "u_s": "(m/s)^2/s", "E": "m^2/s", "v_s": "(m/s)^2/s", "N_c": "(m/s)^2/s",
            "E_c": "(m/s)^2/s", "b_X": "N^2/s", "b_Y": "N^2/s"},
    kept_on_gap=("N", "E"),
)

VERTICAL = FilterDecl(
    name="vertical",
    states=(
        State("D", "m", "depth"),
        State("D_dot", "m/s", "depth rate"),
        State("A", "m", "altitude above the seabed"),
        State("b_Z", "N", "bias force, heave"),
    ),
    measurements=(("depth", "m"), ("altitude", "m")),
    groups=(
        Group("depth", ("depth",), ("D",), 10.0, 1.0, "depth", (), ("D_dot", "b_Z")),
        Group("altitude", ("altitude",), ("A",), 5.0, 5.0, "altitude", r_window=100.0),  # seabed roughness
    ),
    inputs=("tau_Z",),
    fit_groups=(
        FitGroup("q_depth", "q", ("D",)),
        FitGroup("q_depth_rate", "q", ("D_dot",)),
        FitGroup("q_altitude", "q", ("A",)),
        FitGroup("q_bias_z", "q", ("b_Z",)),
        FitGroup("r_depth", "r", ("depth",)),
        FitGroup("r_altitude", "r", ("altitude",)),
    ),
    q_unit={"D": "m^2/s", "D_dot": "(m/s)^2/s", "A": "m^2/s", "b_Z": "N^2/s"},
    kept_on_gap=("D", "A"),
)

FILTERS = {"horizontal": HORIZONTAL, "vertical": VERTICAL}

#: the indices the kernels use, from the declarations above: states S_*, measurement rows Z_* (reordering a
#: declaration moves them; no kernel, the controller or the closed loop writes a number instead)
S_N, S_U, S_E, S_V, S_NC, S_EC, S_BX, S_BY = (HORIZONTAL.state_index(s)
                                              for s in ("N", "u_s", "E", "v_s", "N_c", "E_c", "b_X", "b_Y"))
S_D, S_DD, S_A, S_BZ = (VERTICAL.state_index(s) for s in ("D", "D_dot", "A", "b_Z"))
Z_UBT, Z_VBT, Z_UWT, Z_VWT = (HORIZONTAL.meas_index(m) for m in ("u_bt", "v_bt", "u_wt", "v_wt"))
Z_DEPTH, Z_ALT = (VERTICAL.meas_index(m) for m in ("depth", "altitude"))


def chi2_isf(p, dof):
    """The chi-square quantile exceeded with probability ``p`` (scipy.stats.chi2.isf)."""
    return chdtri(dof, p) if np.ndim(p) else float(chdtri(dof, p))
