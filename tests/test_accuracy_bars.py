"""The bars of issue 24 on the cells without the PLC trace, pooled over
``accuracy.BAR_SEEDS`` (``accuracy_bars.py`` says how and why)."""

from accuracy_bars import bar_tests

(test_corrected_is_no_worse_than_dead_reckoning_or_the_reference_kf,
 test_the_cells_still_lost_are_lost_by_what_the_table_says) = bar_tests(False)
