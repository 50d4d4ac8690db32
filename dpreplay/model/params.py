"""Typed, frozen parameter containers for the vehicle model (thesis ch. 3, app. B, C)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Thruster:
    """One thruster of the vehicle file's ``[[thrusters.units]]``: where it sits and
    along which body direction positive thrust pushes (SNAME body axes at CO)."""

    name: str
    position: tuple  # m (x forward, y starboard, z down)
    direction: tuple  # of positive thrust; normalised when the matrix is built
    tau_max: float = 0.0  # N; 0: the vehicle's thrusters.tau_max
    map: str = ""  # its own thruster map ("sine" or "table", as the vehicle's); "": the vehicle's
    map_a: float = 0.0
    map_b: float = 0.0
    table_thrust: tuple = ()
    table_freq: tuple = ()


def units_from_arms(alpha_deg: float, l) -> tuple:
    """Merlin's eight thrusters from the angle and lever arms of thesis 3.3.2: 1-4
    vertical (positive down) at x = +l1 / -l3, y = +-l2; 5-8 horizontal at alpha to
    the x axis, 0.10 m (l5) above CO, each placed at the foot of the perpendicular
    from CO onto its line of action (the thesis gives arms, not positions; only the
    line of action enters T). T built from these projects l5 (l5 cos alpha in K and
    M), where the printed 3.31 writes l5 itself (docs/thesis-deviations.md)."""
    l1, l2, l3, l4, l5, l6 = l
    s, c = np.sin(np.radians(alpha_deg)), np.cos(np.radians(alpha_deg))
    vert = [("1", (l1, l2)), ("2", (l1, -l2)), ("3", (-l3, -l2)), ("4", (-l3, l2))]
    out = [Thruster(n, (x, y, 0.0), (0.0, 0.0, 1.0)) for n, (x, y) in vert]
    for n, d, N in (("5", (s, -c), -l4), ("6", (s, c), l4), ("7", (s, -c), l6), ("8", (s, c), -l6)):
        # the point N (d_y, -d_x) is perpendicular to d and gives the yaw moment N of row 6 of 3.31
        out.append(Thruster(n, (N * d[1], -N * d[0], -l5), (d[0], d[1], 0.0)))
    return tuple(out)


@dataclass(frozen=True)
class ThrusterParams:
    alpha_deg: float = 45.0
    l: tuple = (0.73, 0.24, 0.73, 0.84, 0.10, 0.84)  # l1..l6, 3.3.2
    units: tuple = field(default_factory=lambda: units_from_arms(45.0, (0.73, 0.24, 0.73, 0.84, 0.10, 0.84)))
    matrix: tuple = ()  # a configuration matrix given as it is (6 rows), instead of the one the units make
    tau_max: float = 1900.0
    map: str = "sine"  # "sine" (eq. 3.29) or "table" (a fitted monotone table)
    map_a: float = 83.0
    map_b: float = 0.0007909
    table_thrust: tuple = ()  # N, increasing (map = "table")
    table_freq: tuple = ()  # Hz
    thrust_gain_fitted: float = 1.0  # what tune found the old map to give (kept for the record)


@dataclass(frozen=True)
class Outfit:
    """A skid or tool package (eq. 3.14): a rigid body with its own weight and buoyancy."""

    name: str
    mass: float
    volume: float
    r_g: tuple
    inertia: tuple = (0.0, 0.0, 0.0)  # about its own CG
    r_b: tuple | None = None  # centre of buoyancy; its CG if not given


@dataclass(frozen=True)
class VehicleModel:
    name: str = "Merlin WR200"
    m: float = 3300.0
    M: np.ndarray = field(default_factory=lambda: np.diag([3320.0, 3320.0, 3320.0, 1970.0, 3215.0, 3037.0]))
    D_q: np.ndarray = field(default_factory=lambda: np.array([1321.0, 2525.0, 2525.0, 192.3, 192.3, 192.3]))
    D_q_neg: np.ndarray = field(default_factory=lambda: np.array([1221.0, 2525.0, 2525.0, 192.3, 192.3, 192.3]))
    D_l: np.ndarray = field(default_factory=lambda: np.zeros(6))
    g: float = 9.81
    rho: float = 1024.0
    W: float = 3300.0 * 9.81
    B: float = 1024.0 * 9.81 * 3.2
    r_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r_b: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -0.16]))
    thrusters: ThrusterParams = field(default_factory=ThrusterParams)
    outfits: tuple = ()  # names of outfits folded in
    available_outfits: dict = field(default_factory=dict, compare=False)

    def __hash__(self):  # arrays are not hashable; models are compared by value only in tests
        return id(self)


def _skew(a) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rigid_body_mass(mass: float, r_g, inertia_cg) -> np.ndarray:
    """M_RB about CO of a body with its CG at r_g (Fossen 2011, eq. 3.44, parallel axes)."""
    r = np.asarray(r_g, float)
    S = _skew(r)
    I_o = np.diag(inertia_cg) - mass * S @ S  # I_o = I_g - m S(r)^2
    top = np.hstack([mass * np.eye(3), -mass * S])
    bottom = np.hstack([mass * S, I_o])
    return np.vstack([top, bottom])


def with_outfits(model: VehicleModel, names) -> VehicleModel:
    """Fold outfits into M and g(eta) (eq. 3.14): masses add; W, B and their
    centroids combine so that the general restoring form 3.24 stays exact."""
    M, W, B = model.M.copy(), model.W, model.B
    Wr, Br = model.W * model.r_g, model.B * model.r_b
    for n in names:
        o = model.available_outfits[n]
        w, b = o.mass * model.g, model.rho * model.g * o.volume
        M = M + rigid_body_mass(o.mass, o.r_g, o.inertia)
        Wr = Wr + w * np.asarray(o.r_g, float)
        Br = Br + b * np.asarray(o.r_b if o.r_b is not None else o.r_g, float)
        W, B = W + w, B + b
    return replace(model, M=M, W=W, B=B, r_g=Wr / W, r_b=Br / B, m=W / model.g, outfits=model.outfits + tuple(names))
