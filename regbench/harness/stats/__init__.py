"""Numbers from records: summaries, bootstrap intervals, paired comparisons, the regression gate and a
sweep's schedule and breakdown values. Imports ``spec`` and ``run``."""
