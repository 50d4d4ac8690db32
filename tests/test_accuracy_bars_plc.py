"""The bars of issue 24 on the cells with the PLC trace, pooled over
``accuracy.BAR_SEEDS`` (``accuracy_bars.py`` says how and why)."""

import pytest

from accuracy_bars import cells, check_lost, check_won

WON, LOST = cells(True)


@pytest.mark.parametrize("plc,kind,dog", WON)
def test_corrected_is_no_worse_than_dead_reckoning_or_the_reference_kf(plc, kind, dog):
    check_won(plc, kind, dog)


@pytest.mark.parametrize("plc,kind,dog", LOST)
def test_the_cells_still_lost_are_lost_by_what_the_table_says(plc, kind, dog):
    check_lost(plc, kind, dog)
