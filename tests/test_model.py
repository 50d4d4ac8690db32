"""Vehicle model against the thesis' numbers and closed forms."""

from dataclasses import replace

import numpy as np
import pytest

from dpreplay.config import replay_settings
from dpreplay.model.dynamics import damping, nu_dot, pack, restoring
from dpreplay.model.kinematics import J, R_b_n, T_theta, heading_error, wrap_pi
from dpreplay.model.params import rigid_body_mass, with_outfits
from dpreplay.model.thrusters import configuration_matrix, freq_from_thrust, thrust_from_freq


@pytest.fixture(scope="module")
def merlin():
    return replay_settings()[1]


def test_shipped_toml_holds_the_thesis_numbers(merlin):
    # 3.4 "System Inertia Matrix (including added mass)"
    assert np.allclose(np.diag(merlin.M)[:3], 3320.0)
    assert round(merlin.M[3, 5]) == round(merlin.M[5, 3]) == -120 and round(merlin.M[4, 5]) == 7  # app. B's to 3 decimals
    assert (merlin.M[3, 3], merlin.M[4, 4], merlin.M[5, 5]) == (1970.0, 3215.0, 3037.0)
    # app. C: C.1, C.2, C.3; rotations (X + Y) / 20 (3.23), printed 192 in 3.4
    assert merlin.D_q[0] == 1321.0 and merlin.D_q_neg[0] == 1221.0 and merlin.D_q[1] == 2525.0
    assert round(merlin.D_q[5]) == 192 and merlin.D_q[5] == pytest.approx((1321 + 2525) / 20, abs=0.05)
    # 3.2.3: W = m g (m 3300), B = rho g V (1024, 3.2)
    assert merlin.W == pytest.approx(3300 * 9.81) and merlin.B == pytest.approx(1024 * 9.81 * 3.2)


PRINTED_T = np.array([  # 3.4 "The Thruster Configuration Matrix" (M row's 8th entry restored from 3.31)
    [0, 0, 0, 0, 0.71, 0.71, 0.71, 0.71],
    [0, 0, 0, 0, -0.71, 0.71, -0.71, 0.71],
    [1, 1, 1, 1, 0, 0, 0, 0],
    [0.24, -0.24, -0.24, 0.24, -0.10, 0.10, -0.10, 0.10],
    [-0.73, -0.73, 0.73, 0.73, -0.10, -0.10, -0.10, -0.10],
    [0, 0, 0, 0, -0.84, 0.84, 0.84, -0.84]])


def test_configuration_matrix_from_the_thrusters_positions_is_3_31_with_l5_projected(merlin):
    """T computed from the vehicle file's [[thrusters.units]] (d and r x d) is the
    printed 3.31 except the horizontal thrusters' roll and pitch arms, which come out
    l5 cos 45 = 0.0707 m, not l5 (the printed matrix does not project the 0.10 m
    height of a thrust at 45 deg onto x and y)."""
    T = configuration_matrix(merlin.thrusters)
    assert T.shape == (6, 8) and np.linalg.matrix_rank(T) == 6
    expected = PRINTED_T.copy()
    expected[3:5, 4:] = np.sign(PRINTED_T[3:5, 4:]) * 0.10 * np.cos(np.radians(45))
    expected[:2, 4:] = np.sign(PRINTED_T[:2, 4:]) * np.cos(np.radians(45))
    assert np.allclose(T, expected, atol=1e-6)
    from dpreplay.model.params import ThrusterParams

    assert np.allclose(configuration_matrix(ThrusterParams()), T, atol=1e-6)  # the arms of 3.3.2 give the same
    printed = replace(merlin.thrusters, matrix=tuple(map(tuple, PRINTED_T)))
    assert np.array_equal(configuration_matrix(printed), PRINTED_T)  # a matrix given as it is


def test_the_products_of_inertia_keep_app_b_principal_moments(merlin):
    """The vehicle file's products of inertia (app. B's, turned to SNAME as 3.4 turns
    x-z and y-z) with app. B's moments about the CG give app. B's principal moments
    (1806.195, 2900.234, 3065.331 kg m^2); flipping the sign of one product alone
    does not (2900.286, 3065.286)."""
    I = np.array([[1819.601608273, merlin.M[3, 4], merlin.M[3, 5]],
                  [merlin.M[3, 4], 3064.990196615, merlin.M[4, 5]],
                  [merlin.M[3, 5], merlin.M[4, 5], 2887.168166629]])
    assert np.allclose(np.sort(np.linalg.eigvalsh(I)), [1806.195, 2900.234, 3065.331], atol=2e-3)
    J = I.copy()
    J[0, 1] = J[1, 0] = -I[0, 1]
    assert not np.allclose(np.sort(np.linalg.eigvalsh(J)), [1806.195, 2900.234, 3065.331], atol=2e-2)
    assert merlin.M[3, 5] == pytest.approx(-120.37) and merlin.M[4, 5] == pytest.approx(7.208)  # 3.4's -120, 7


def test_the_thruster_map_kernel_against_its_formulas():
    """One compiled map for the allocation and the tables: eq. 3.29 for the sine map,
    odd linear interpolation for a table (RexROV 2: F = k w|w|, so f grows as sqrt F),
    clipped at the vehicle's limit."""
    from dpreplay.config import replay_settings

    _, rex = replay_settings(sets=['vehicle.name="rexrov2"'])
    F = np.linspace(-1700.0, 1700.0, 69)
    k = 0.026546960744430276
    f = freq_from_thrust(F, rex.thrusters)
    Fc = np.clip(F, -1540, 1540)
    assert np.allclose(f, np.sign(Fc) * np.sqrt(np.abs(Fc) / k) / (2 * np.pi), atol=0.08)  # the table's chords
    _, merlin = replay_settings()
    assert np.allclose(freq_from_thrust(F, merlin.thrusters), 83.0 * np.sin(0.0007909 * F))


def test_the_second_vehicle_file_gives_its_published_allocation_matrix():
    """The six-thruster RexROV 2 file: T from its thrusters' poses equals the TAM the
    UUV Simulator package publishes (rexrov2_control/config/TAM.yaml, ROS axes),
    turned to SNAME (y and z, and the moments about them, change sign)."""
    from dpreplay.config import replay_settings

    _, rex = replay_settings(sets=['vehicle.name="rexrov2"'])
    tam = np.array([
        [0.0, 0.2588192276583895, 0.0, 0.0, 0.9063078136609996, 0.9063078136609996],
        [0.9999999999999744, 0.0, 0.3826835895134471, 0.3826835895134471, 0.4226182046445928, -0.4226182046445928],
        [0.0, 0.9659257773733522, 0.9238794674182862, -0.9238794674182862, 0.0, 0.0],
        [-0.23729999999999393, 0.0, -0.6957355424885819, -0.6957355424885819, -0.10159741639656011, 0.10159741639656011],
        [0.0, 0.946145736358475, -0.7995252448269914, 0.7995253373805782, 0.2178763984041043, 0.2178763984041043],
        [0.4877999999999876, 0.0, 0.3311744245549398, 0.33117433217493447, -0.7638899192332406, 0.7638899192332406]])
    T = configuration_matrix(rex.thrusters)
    assert T.shape == (6, 6)
    assert np.allclose(T, np.diag([1, -1, -1, 1, -1, -1]) @ tam, atol=1e-6)
    from dpreplay.model.thrusters import limits, signal_names

    assert signal_names(rex.thrusters, "thrust") == [f"thrust_{i}" for i in range(1, 7)]
    assert (limits(rex.thrusters) == 1540.0).all()
    assert rex.M[3, 5] == pytest.approx(-33.41) and rex.B - rex.W == pytest.approx(263.5, abs=0.1)


def test_thruster_map_eq_329_and_inverse(merlin):
    tp = merlin.thrusters
    assert freq_from_thrust(1900.0, tp) == pytest.approx(83 * np.sin(0.0007909 * 1900))  # ~82.8 Hz
    F = np.linspace(-1900, 1900, 41)
    assert np.allclose(thrust_from_freq(freq_from_thrust(F, tp), tp), F)
    assert freq_from_thrust(-500.0, tp) == -freq_from_thrust(500.0, tp)  # "valid for negative force"


def test_restoring_is_stable_in_roll_and_pitch(merlin):
    p = pack(merlin)
    B = merlin.B
    for a in (0.05, 0.2, -0.1):
        g_roll = restoring(np.array([0, 0, 0, a, 0, 0.0]), p)
        g_pitch = restoring(np.array([0, 0, 0, 0, a, 0.0]), p)
        # M nu_dot = -g: a restoring moment has the sign of the angle; BG = 0.16 m
        assert g_roll[3] == pytest.approx(0.16 * B * np.sin(a)) and np.sign(g_roll[3]) == np.sign(a)
        assert g_pitch[4] == pytest.approx(0.16 * B * np.sin(a)) and np.sign(g_pitch[4]) == np.sign(a)
    # heave: W - B of the thesis' numbers (3300 kg against 3.2 m^3 at 1024) is 228 N heavy
    assert restoring(np.zeros(6), p)[2] == pytest.approx(-(merlin.W - merlin.B))


def test_damping_asymmetric_surge_and_quadratic(merlin):
    p = pack(merlin)
    assert damping(np.array([1.0, 0, 0, 0, 0, 0]), p)[0] == 1321.0
    assert damping(np.array([-1.0, 0, 0, 0, 0, 0]), p)[0] == -1221.0
    assert damping(np.array([0, 0.5, 0, 0, 0, 0]), p)[1] == pytest.approx(2525 * 0.25)


def test_terminal_velocity_under_full_surge_force(merlin):
    """Closed form: steady surge with tau_X = X|u|u u^2 (no current)."""
    from dpreplay.model.dynamics import rk4_step

    p = pack(merlin)
    tau = np.array([1321.0 * 0.8 ** 2, 0, merlin.B - merlin.W, 0, 0, 0])
    x = np.zeros(12)
    for _ in range(3000):
        x = rk4_step(x, np.zeros(3), tau, p, 0.02)
    assert x[6] == pytest.approx(0.8, abs=1e-3)


def test_current_drags_a_passive_vehicle_to_the_current_speed(merlin):
    from dpreplay.model.dynamics import rk4_step

    p = pack(merlin)
    tau = np.array([0, 0, merlin.B - merlin.W, 0, 0, 0])
    x = np.zeros(12)
    cur = np.array([0.3, -0.2, 0.0])
    for _ in range(20000):
        x = rk4_step(x, cur, tau, p, 0.02)
    # closed form of M u_r' = -d |u_r| u_r: u_r(t) = u_r0 / (1 + d |u_r0| t / M); the vehicle
    # starts at rest, so u_r0 = -0.3 (surge- coefficient 1221) and v_r0 = +0.2
    t = 400.0
    ur = -0.3 / (1 + 1221.0 / 3320.0 * 0.3 * t)
    vr = 0.2 / (1 + 2525.0 / 3320.0 * 0.2 * t)
    assert x[6] - 0.3 == pytest.approx(ur, rel=1e-3) and x[7] + 0.2 == pytest.approx(vr, rel=1e-3)


def test_kinematics_closed_forms():
    rng = np.random.default_rng(3)
    for _ in range(50):
        phi, th, psi = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0, 2 * np.pi)
        R = R_b_n(phi, th, psi)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        # T_Theta inverts the Euler-rate relation: omega = T^-1 Theta_dot (5.1)
        Ti = np.array([[1, 0, -np.sin(th)], [0, np.cos(phi), np.cos(th) * np.sin(phi)], [0, -np.sin(phi), np.cos(th) * np.cos(phi)]])
        assert np.allclose(T_theta(phi, th) @ Ti, np.eye(3))
        Jm = J(np.array([0, 0, 0, phi, th, psi]))
        assert np.allclose(Jm[:3, :3], R)


def test_heading_error_always_in_half_open_interval():
    rng = np.random.default_rng(4)
    a = np.concatenate([rng.uniform(-10, 10, 2000), [0, np.pi, -np.pi, 2 * np.pi, 3 * np.pi]])
    b = np.concatenate([rng.uniform(-10, 10, 2000), [np.pi, 0, 0, 0, 0]])
    for x, y in zip(a, b):
        e = heading_error(x, y)
        assert -np.pi < e <= np.pi
        assert np.isclose(np.cos(e), np.cos(x - y)) and np.isclose(np.sin(e), np.sin(x - y))
    assert wrap_pi(-np.pi) == pytest.approx(np.pi)


def test_as_flown_heading_error_reproduces_the_appendix_d_sign_error():
    # psi = 10 deg, psi_d = 350 deg... error -340 deg: right answer +20 deg
    e_ok = heading_error(np.radians(10), np.radians(350))
    e_flown = heading_error(np.radians(10), np.radians(350), as_flown=True)
    assert np.degrees(e_ok) == pytest.approx(20)
    assert np.degrees(e_flown) == pytest.approx(700)  # ERROR := 2 pi - ERROR


def test_skid_outfit_adds_mass_weight_and_buoyancy(merlin):
    sk = merlin.available_outfits["skid"]
    m2 = with_outfits(merlin, ["skid"])
    assert m2.M[0, 0] == pytest.approx(merlin.M[0, 0] + 433.669)
    assert m2.W - merlin.W == pytest.approx(433.669 * 9.81)
    assert m2.B - merlin.B == pytest.approx(1024 * 9.81 * 0.369757350897)
    assert np.allclose(m2.M, m2.M.T) and np.all(np.linalg.eigvalsh(m2.M) > 0)
    # the heavy skid below CO (z = +1.0 m) makes the vehicle stiffer in roll
    p1, p2 = pack(merlin), pack(m2)
    eta = np.array([0, 0, 0, 0.1, 0, 0])
    assert restoring(eta, p2)[3] > restoring(eta, p1)[3]
    Mrb = rigid_body_mass(sk.mass, sk.r_g, sk.inertia)
    assert np.allclose(Mrb, Mrb.T)


def test_nu_dot_zero_at_equilibrium(merlin):
    p = pack(merlin)
    tau = np.array([0, 0, merlin.B - merlin.W, 0, 0, 0])
    assert np.allclose(nu_dot(np.zeros(6), np.zeros(6), np.zeros(6), tau, p), 0.0)


def test_a_thruster_may_have_its_own_map_and_limit(tmp_path):
    """A vehicle file entry with its own map and limit: that thruster's frequency
    follows its map and its thrust stops at its limit; the others keep the
    vehicle's. A map without its kind, or a bad table, is a ConfigError naming the entry."""
    from importlib import resources

    from dpreplay.config import replay_settings
    from dpreplay.errors import ConfigError
    from dpreplay.model.thrusters import freq_per_thruster, limits

    text = resources.files("dpreplay.data").joinpath("vehicles", "rexrov2.toml").read_text()
    own = text.replace('name = "6"                # id 5', 'tau_max = 800.0\nmap = "sine"\nmap_a = 40.0\nmap_b = 0.001\n'
                       'name = "6"                # id 5')
    path = tmp_path / "v.toml"
    path.write_text(own)
    _, v = replay_settings(sets=[f'vehicle.name="{path}"'])
    assert list(limits(v.thrusters)) == [1540.0] * 5 + [800.0]
    f = freq_per_thruster(np.full(6, 1000.0), v.thrusters)
    assert f[5] == pytest.approx(40.0 * np.sin(0.001 * 800.0))  # its own map, at its own limit
    assert np.allclose(f[:5], f[0]) and f[0] == pytest.approx(np.sqrt(1000.0 / 0.026546960744430276) / (2 * np.pi),
                                                               abs=0.1)
    for bad, key in (('map_a = 40.0\nname = "6"', "units[5].map"), ('map = "table"\ntable_thrust = [0, 10]\n'
                                                                     'table_freq = [5, 1]\nname = "6"', "units[5].table_thrust")):
        path.write_text(text.replace('name = "6"', bad, 1))
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
            replay_settings(sets=[f'vehicle.name="{path}"'])
