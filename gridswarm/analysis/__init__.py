"""Small-signal analysis: the sampled closed loop linearised, its modes and predicted
rates, its stability limits, the ``modes`` command and the loop-aware ``select``.
"""
