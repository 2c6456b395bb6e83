"""MCAP files of a run: the writer (and its fast path for messages) and the reader."""
