"""Allocation and reference models against closed forms."""

import numpy as np
import pytest

from dpreplay.config import replay_settings
from dpreplay.control.allocation import pseudo_inverse
from dpreplay.control.controller import N_DIAG, controller_step, initial_memory
from dpreplay.control.params import ControlConfig, pack_control
from dpreplay.control.reference import low_pass
from dpreplay.model.dynamics import pack
from dpreplay.model.thrusters import configuration_matrix
from oracles import allocate, velocity_reference


@pytest.fixture(scope="module")
def T():
    return configuration_matrix(replay_settings()[1].thrusters)


def test_feasible_tau_is_reproduced_exactly(T):
    rng = np.random.default_rng(21)
    tau = rng.normal(0, [300, 300, 300, 50, 50, 100], (500, 6))
    al = allocate(tau, T, 1900.0)
    assert (al.scale == 1).all()
    assert np.allclose(al.achieved, tau, atol=1e-9) and np.allclose(al.residual, 0, atol=1e-9)
    # the unweighted solution is the pseudo-inverse of eq. 3.34
    assert np.allclose(pseudo_inverse(T), T.T @ np.linalg.inv(T @ T.T))


def test_infeasible_tau_is_scaled_keeping_its_direction(T):
    rng = np.random.default_rng(22)
    tau = rng.normal(0, 8000, (200, 6))
    al = allocate(tau, T, 1900.0)
    big = al.scale < 1
    assert big.any()
    assert np.allclose(np.abs(al.tau_u[big]).max(axis=1), 1900.0)
    cos = np.sum(al.achieved * tau, axis=1) / (np.linalg.norm(al.achieved, axis=1) * np.linalg.norm(tau, axis=1))
    assert np.allclose(cos, 1.0)
    assert al.saturated[big].any(axis=1).all() and not al.saturated[~big].any()


def test_a_failed_thruster_is_removed_and_the_rest_reallocated(T):
    avail = np.ones(8, bool)
    avail[4] = False  # horizontal thruster 5
    tau = np.array([400.0, -200.0, 100.0, 10.0, -20.0, 150.0])
    al = allocate(tau, T, 1900.0, available=avail)
    assert al.tau_u[0, 4] == 0.0
    # three horizontal thrusters still span surge, sway and yaw (and the small K, M coupling):
    # the residual is what the failed thruster's loss makes unreachable
    T7 = T[:, avail]
    best = T7 @ np.linalg.lstsq(T7, tau, rcond=None)[0]
    assert np.allclose(al.achieved[0], best, atol=1e-9)


def test_weights_shift_effort_between_thrusters(T):
    tau = np.array([500.0, 0, 0, 0, 0, 0])
    w = np.ones(8)
    w[[4, 5]] = 10.0  # make 5 and 6 expensive
    a0, a1 = allocate(tau, T, 1900.0), allocate(tau, T, 1900.0, weights=w)
    assert np.allclose(a1.achieved, tau) and abs(a1.tau_u[0, 4]) < abs(a0.tau_u[0, 4])


def test_the_compiled_allocation_step_equals_the_array_allocation():
    """replay and the closed loop run ``allocate_step`` (compiled, one cycle); the
    tests and capability use ``allocate`` (numpy, many at once): the same forces,
    scale, achieved force and saturation, feasible or not, on both vehicles, with a
    failed thruster and with per-thruster limits."""
    from dataclasses import replace

    from dpreplay.control.allocation import alloc_setup, saturated
    from dpreplay.control.controller import allocate_step
    from dpreplay.model.thrusters import freq_from_thrust, freq_per_thruster

    rng = np.random.default_rng(11)
    for sets in ([], ['vehicle.name="rexrov2"']):
        _, model = replay_settings(sets=sets)
        r = len(model.thrusters.units)
        units = tuple(replace(u, tau_max=900.0 + 100.0 * i) for i, u in enumerate(model.thrusters.units))
        # the last thruster with a map of its own (a linear table: f = F / 20)
        units = units[:-1] + (replace(units[-1], map="table", table_thrust=(0.0, 2000.0), table_freq=(0.0, 100.0)),)
        for m, ctrl in ((model, ControlConfig()), (model, ControlConfig(available=(False,) + (True,) * (r - 1))),
                        (replace(model, thrusters=replace(model.thrusters, units=units)), ControlConfig())):
            al = alloc_setup(m, ctrl)
            tau = rng.normal(0, 1500, (40, 6)) * np.array([1, 1, 1, 0.1, 0.1, 0.5])
            ref = allocate(tau, al.T, al.tau_max, np.array(ctrl.available or [True] * r, bool))
            for k in range(len(tau)):
                u, f, ach = np.zeros(r), np.zeros(r), np.zeros(6)
                scale = allocate_step(tau[k], *al, u, f, ach)
                assert np.allclose(u, ref.tau_u[k], atol=1e-9) and scale == pytest.approx(ref.scale[k])
                assert np.allclose(ach, ref.achieved[k], atol=1e-9)
                assert (saturated(u, al.tau_max) == ref.saturated[k]).all()
                assert np.allclose(f, freq_per_thruster(u, m.thrusters), atol=1e-12)
                assert np.allclose(f[:-1], freq_from_thrust(u[:-1], m.thrusters), atol=1e-12)
                if m.thrusters.units[-1].map:
                    assert f[-1] == pytest.approx(u[-1] / 20.0)
            assert (ref.scale < 1).any() and (ref.scale == 1).any()  # both cases were met


@pytest.mark.parametrize("zeta", [1.0, 0.7])
def test_reference_model_step_matches_the_analytic_second_order_response(zeta):
    h, w = 0.001, 0.5
    t = np.arange(0, 30, h)
    nu, a = velocity_reference(np.ones_like(t), h, w, zeta, np.inf)
    if zeta == 1.0:
        exact = 1 - (1 + w * t) * np.exp(-w * t)
    else:
        wd = w * np.sqrt(1 - zeta ** 2)
        exact = 1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    assert np.max(np.abs(nu - exact)) < 2e-3
    assert np.allclose(a, np.gradient(nu, h), atol=1e-3)


def test_reference_model_saturates_the_desired_acceleration_not_the_jerk():
    """5.6: the acceleration is saturated. With omega = 1 and a 0.1 m/s^2 limit a jerk
    clip let the desired acceleration reach 0.165 m/s^2; now it stays at 0.1, and a
    2 m/s step takes the 20 s that 0.1 m/s^2 allows."""
    h = 0.01
    t = np.arange(0, 40, h)
    nu, a = velocity_reference(np.full_like(t, 2.0), h, 1.0, 1.0, 0.1)
    assert np.abs(a).max() <= 0.1 + 1e-12 and np.abs(a).max() == pytest.approx(0.1)
    assert np.allclose(np.diff(nu), h * a[1:])  # nu_d integrates its acceleration
    assert t[np.argmax(nu > 1.9)] > 18.0
    free, _ = velocity_reference(np.full_like(t, 2.0), h, 1.0, 1.0, np.inf)
    assert t[np.argmax(free > 1.9)] < 6.0


def test_the_controller_runs_the_reference_model_kernel():
    """controller_step's desired velocity is velocity_reference's, sample for sample."""
    cfg = ControlConfig(ref_omega=(1.0, 1.0, 1.0, 1.0), ref_acc_max=(0.1, 0.1, 0.1, 0.05))
    cp, cs = pack_control(cfg), initial_memory(cfg)
    p = pack(replay_settings()[1])
    h, n = 0.1, 300
    raw = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    got = []
    tau, diag = np.zeros(6), np.zeros(N_DIAG)
    z6 = np.zeros(6)
    for k in range(n):
        got.append(cs[0].ref_x[0])
        controller_step(cs, cp, p, h if k > 0 else 0.0, z6, z6, z6, z6, True, raw, 0, tau, diag)
    nu, _ = velocity_reference(np.full(n, 0.5), h, 1.0, 1.0, 0.1)
    assert np.array_equal(np.array(got)[1:], nu[:-1])


def test_low_pass_first_order_step():
    h, T = 0.1, 4.0
    t = np.arange(0, 40, h)
    y = low_pass(np.ones_like(t), h, T)
    assert np.allclose(y, 1 - np.exp(-t / T), atol=1e-12)
