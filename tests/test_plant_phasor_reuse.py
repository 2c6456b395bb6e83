"""The phasor plant keeps its last network solve: measuring between steps changes nothing.

::

    ring:20, phasor plant, set points changed every period, DG7 tripped half-way

      sim A:  measure -> set points -> advance -> measure -> set points -> advance ...
      sim B:  the same, its kept solve forgotten before every advance

    DG i at bus i (the injections written in place), the DGs' buses shuffled (a scatter),
    DG2 moved to bus 1 (two DGs on a bus: a sparse product), and the dense form.

A measurement solves the network at the state it reports and the next step's first stage asks
for the same state, so the plant keeps that solve while the state, the set points and the
network stand. Sim A (reusing) and sim B (solving afresh at every stage) must end in the same
state to the last digit, whatever changed in between: the set points every period, a DG trip.
The shuffled and shared-bus layouts must also give the dense form's numbers to round-off (1e-9
of each quantity's scale). No timing here (``bench/plant.py`` times it).
"""

import dataclasses

import numpy as np
import pytest

from plant.model import Simulator
from plant.systems import ring

N = 20
TICKS = 40


def _layout(kind: str):
    s = ring(N)
    if kind == "shuffled":
        order = np.random.default_rng(3).permutation(N) + 1
        return dataclasses.replace(s, dg_bus=tuple(int(b) for b in order))
    if kind == "shared":
        return dataclasses.replace(s, dg_bus=(1, 1, *s.dg_bus[2:]))
    return s


def _run(system, sparse: bool, reuse: bool) -> tuple[np.ndarray, np.ndarray]:
    sim = Simulator(system, model="phasor", sparse=sparse)
    sim.initialise("steady", warmup=0.0)
    w0, v0 = sim.nominal_setpoints()
    rng = np.random.default_rng(5)
    seen = []
    for k in range(TICKS):
        seen.append(sim.measure().p)
        sim.set_setpoints(w0 + rng.uniform(-0.2, 0.2, N), v0 + rng.uniform(-2.0, 2.0, N))
        if k == TICKS // 2:
            sim.apply_event("dg_trip", dg=7)
        if not reuse:  # forget the kept solve: every stage solves the network afresh
            sim._engine._term = ()
        sim.advance(1e-3)
    return sim._engine.x.copy(), np.array(seen)


@pytest.mark.parametrize("kind", ["in_place", "shuffled", "shared", "dense"])
def test_measuring_between_steps_changes_nothing(kind):
    system = _layout("in_place" if kind == "dense" else kind)
    sparse = kind != "dense"
    reused, seen = _run(system, sparse, reuse=True)
    fresh, _ = _run(system, sparse, reuse=False)
    assert np.ptp(seen[:, 0]) > 10.0  # the set points moved the powers: the runs did something
    assert np.array_equal(reused, fresh)


@pytest.mark.parametrize("kind", ["shuffled", "shared"])
def test_sparse_layouts_match_the_dense_form(kind):
    system = _layout(kind)
    a, _ = _run(system, sparse=True, reuse=True)
    b, _ = _run(system, sparse=False, reuse=True)
    for row, name in enumerate(("delta", "P", "Q")):
        scale = float(np.max(np.abs(b[row])))
        assert np.max(np.abs(a[row] - b[row])) <= 1e-9 * scale, name
