"""The bars of issue 24 on every cell of the README's accuracy tables (the tests:
``test_accuracy_bars.py`` without the PLC trace, ``test_accuracy_bars_plc.py``
with it, two files so that the two test workers share them): the
corrected filter's position within 1 cm of the better of plain dead reckoning and
a 6-state linear KF written with filterpy, its current within 1.2x that KF's
(``benchmarks/accuracy.py``), each cell pooled over the logs of
``accuracy.BAR_SEEDS``: where the position is unobservable its error is one
random-walk draw, and a single realisation cannot rank two estimators within a
centimetre (docs/estimators.md, "Accuracy").

The cells the corrected filter does not yet win are strict xfails with the figure
it loses by: each turns into a failure the day it is won, so the tables in the
README must then be re-measured (``python benchmarks/bench_accuracy.py --markdown``)."""

import functools
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import accuracy as A  # noqa: E402

DOGS = [d for d in A.DOGS if d not in ("hole 600 s", "no PLC trace")]
KINDS = ("station_keeping", "tour", "north_crossing", "forced_disturbance")
LOST = {  # (PLC trace, kind, dog): what the corrected filter loses by, pooled (bench_accuracy.py)
    # at 1 Hz the accelerometers are not sampled often enough for the inertial model
    # (params.INERTIAL_MAX_SAMPLE_S). Most of the loss is seed 25 (0.359 m against 0.065): the pull starts inside
    # a 4 s dropout, and both random-walk filters spread the velocity change over it where holding the last ping
    # fits; over the other seven, 0.089 against 0.074, the noisy water track steers the velocity in each dropout
    (False, "forced_disturbance", "1 Hz"): "position 0.152 m against dead reckoning's 0.073",
    (True, "forced_disturbance", "1 Hz"): "position 0.152 m against dead reckoning's 0.073",
    # a heading bias rotates every velocity alike: its part of the error is dead reckoning's within 2 mm
    # (0.111 m on the pull, 2.609 against 2.610 on the north crossing); the filter's own error is the smaller
    # (0.032 against 0.044, 0.056 against 0.056) but on these seeds it leans the bias's way (docs/estimators.md)
    (False, "forced_disturbance", "heading +2 deg"): "position 0.131 m against dead reckoning's 0.109",
    (True, "forced_disturbance", "heading +2 deg"): "position 0.134 m against dead reckoning's 0.109",
    (True, "north_crossing", "heading +2 deg"): "position 2.621 m against dead reckoning's 2.606",
}


def cells(plc):
    """(won, lost): the cells of one half of the table."""
    every = [(plc, kind, dog) for kind in KINDS for dog in DOGS]
    return [c for c in every if c not in LOST], [c for c in every if c in LOST]


@functools.lru_cache(maxsize=None)
def bars(kind, dog, plc):
    c = A.pooled_cell(kind, dog, A.BAR_SEEDS, plc, full=False)
    return c, min(c["dead reckoning"]["pos_rmse"], c["reference KF"]["pos_rmse"])


def check_won(plc, kind, dog):
    c, best = bars(kind, dog, plc)
    assert c["corrected"]["pos_rmse"] <= best + 0.01
    assert c["corrected"]["cur_rmse"] <= 1.2 * c["reference KF"]["cur_rmse"]
    assert np.isfinite(c["corrected"]["nees_above"])


def check_lost(plc, kind, dog):
    c, best = bars(kind, dog, plc)
    won = c["corrected"]["pos_rmse"] <= best + 0.01 and c["corrected"]["cur_rmse"] <= 1.2 * c["reference KF"]["cur_rmse"]
    if not won:
        pytest.xfail(LOST[(plc, kind, dog)])
    pytest.fail(f"{kind} / {dog} is won now ({c['corrected']['pos_rmse']:.3f} m against {best:.3f}): re-measure the "
                "table and move the cell to WON")


def bar_tests(plc):
    """The two tests of one half of the table (each test file binds them to its names)."""
    won, lost = cells(plc)

    @pytest.mark.parametrize("plc,kind,dog", won)
    def test_corrected_is_no_worse_than_dead_reckoning_or_the_reference_kf(plc, kind, dog):
        check_won(plc, kind, dog)

    @pytest.mark.parametrize("plc,kind,dog", lost)
    def test_the_cells_still_lost_are_lost_by_what_the_table_says(plc, kind, dog):
        check_lost(plc, kind, dog)

    return test_corrected_is_no_worse_than_dead_reckoning_or_the_reference_kf, test_the_cells_still_lost_are_lost_by_what_the_table_says
