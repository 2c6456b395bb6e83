"""Shared fixtures. Fixtures that start anything yield it and always tear it down."""

import os

# small matrices: threaded OpenBLAS only costs here (see swarm/cli.py)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
