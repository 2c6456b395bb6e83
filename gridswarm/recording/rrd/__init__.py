"""Rerun ``.rrd`` files of a run: the writer (the only Rerun calls), the series it
draws, and how they look."""
