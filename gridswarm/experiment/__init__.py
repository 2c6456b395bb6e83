"""One experiment, in memory: scenario files, run metadata, the in-process engine, the
report's metrics and the plots of a run.

Nothing here opens a bus session or reads a recording; the rooms above it do.
"""
