"""The bundled thesis tables hold the printed numbers (spot checks against the text)."""

import os
import tomllib

import numpy as np
import pandas as pd
import pytest

from conftest import DATA

T = os.path.join(DATA, "thesis")


def test_tow_tank_table_10_and_the_printed_surge_fit():
    d = pd.read_csv(os.path.join(T, "tow-tank-drag.csv"), comment="#")
    assert d.shape == (11, 4)
    assert d.loc[d.velocity_m_s == 1.0, "drag_surge_pos_N"].item() == 1324
    assert d.loc[d.velocity_m_s == 1.15, "drag_sway_pos_N"].item() == 3408
    # least squares of F = k |u| u through the positive-surge points gives C.1's 1321
    s = d.dropna(subset=["drag_surge_pos_N"])
    u2 = s.velocity_m_s.to_numpy() ** 2
    k = float(u2 @ s.drag_surge_pos_N.to_numpy() / (u2 @ u2))
    assert round(k) == 1321


def test_pull_test_tables():
    t3 = pd.read_csv(os.path.join(T, "pull-test-single-thruster.csv"), comment="#")
    assert len(t3) == 13 and t3.thrust_N.iloc[-1] == 1900 and t3.frequency_Hz.iloc[-1] == 83
    # eq. 3.29 near the end point it was fitted to: 82.81 Hz at 1900 N (its peak is at 1986 N)
    assert 83 * np.sin(0.0007909 * 1900) == pytest.approx(82.81, abs=0.01)
    c = pd.read_csv(os.path.join(T, "pull-test-appc.csv"), comment="#")
    assert len(c) == 12 and c.pull_force_kg.max() == 550


def test_mass_data_app_b():
    m = tomllib.load(open(os.path.join(T, "merlin-mass-data.toml"), "rb"))
    assert m["vehicle"]["mass_kg"] == pytest.approx(3019.249)
    assert m["vehicle"]["inertia_cog_kg_m2"]["Ixx"] == pytest.approx(1819.6, abs=0.1)
    assert m["skid"]["mass_kg"] == pytest.approx(433.669)
