import numpy as np
import pytest

from dpreplay.seawater import depth_from_pressure, gravity, pressure_from_depth


def test_unesco_1983_check_value():
    # UNESCO technical papers in marine science 44 (1983), DEPTH check value
    assert depth_from_pressure(10000.0, 30.0) == pytest.approx(9712.653, abs=5e-4)


def test_gravity_at_equator_is_the_formula_constant():
    assert gravity(0.0, 0.0) == pytest.approx(9.780318, abs=1e-9)


def test_depth_shrinks_towards_the_poles_and_grows_with_pressure():
    p = np.array([10.0, 100.0, 1000.0])
    d_eq, d_pole = depth_from_pressure(p, 0.0), depth_from_pressure(p, 90.0)
    assert np.all(d_pole < d_eq)
    assert np.all(np.diff(d_eq) > 0)
    # near the surface a decibar is about a metre of seawater
    assert depth_from_pressure(9.229, 58.5) == pytest.approx(9.14, abs=0.01)


def test_pressure_from_depth_inverts():
    z = np.array([0.5, 30.0, 3000.0])
    assert depth_from_pressure(pressure_from_depth(z, 58.5), 58.5) == pytest.approx(z, abs=1e-6)
