"""The report's plots: events labelled, drops as a strip of counts, tripped DGs out of range.

::

    v_od |  DG1 ------------------          | trip DG2 (label)
         |  DG2 ---------x (not drawn on)   |
         +---------------------------------------> t
    drops|  ▮ ▮▮  ▮    (counts per 10 ms, from the summaries)

Built on a synthetic run: DG2 trips at 0.5 s and reads 0 V from then on, link 2->1 drops
messages summarised per 10 ms.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from bus import messages as bm
from gridswarm.experiment.metrics import Trajectory
from gridswarm.experiment.plots import PANELS, figure, link_counts, plot_runs


def _run(with_drops: bool = True) -> Trajectory:
    t = np.round(np.arange(1001) * 1e-3, 12)
    v = np.column_stack([379.0 + np.exp(-5 * t), 378.0 + np.exp(-5 * t)])
    tripped = np.zeros(v.shape, dtype=bool)
    tripped[501:, 1] = True
    v[501:, 1] = 0.0  # what the plant reports for a tripped DG
    w = np.full_like(v, 314.16)
    w[501:, 1] = 0.0
    events = [bm.Event(run="r", tick=500, t=0.5, sender="plant/main", kind="trip", dg=2,
                       text="DG2 tripped")]
    if with_drops:
        events += [bm.Event(run="r", tick=k, t=k * 1e-3, sender="agent/dg1", kind="drops",
                            link="2->1", value=float(k % 7 + 1)) for k in range(10, 500, 10)]
    return Trajectory(t=t, v_od=v, omega=w, p=np.zeros_like(v), q=np.zeros_like(v),
                      mp=np.ones(2), tripped=tripped, events=tuple(events), edges=((1, 2),))


@pytest.mark.parametrize("panel", ["voltage", "frequency"])
def test_a_tripped_dg_does_not_set_the_y_range(panel):
    fig = figure(panel, [("r", _run())])
    lo, _ = fig.axes[0].get_ylim()
    plt.close(fig)
    assert lo > 250.0  # 0 V / 0 rad/s after the trip are not drawn


def test_events_are_labelled_lines_and_drops_a_strip_of_counts():
    fig = figure("voltage", [("r", _run())])
    main, strip = fig.axes
    assert any("trip DG2" in text.get_text() for text in main.texts)
    bars = strip.patches
    assert len(bars) == 2 * 49  # dropped and delayed bars, one pair per window
    assert sum(b.get_height() for b in bars) == sum(link_counts(_run())[1])
    plt.close(fig)


def test_without_drops_there_is_no_strip():
    fig = figure("voltage", [("r", _run(with_drops=False))])
    assert len(fig.axes) == 1
    plt.close(fig)


def test_several_runs_overlay_in_one_figure_per_panel(tmp_path):
    written = plot_runs([("a", _run()), ("b", _run(with_drops=False))], tmp_path)
    assert [p.name for p in written] == [f"{panel}.png" for panel in PANELS]
    fig = figure("voltage", [("a", _run()), ("b", _run(with_drops=False))])
    assert {line.get_color() for line in fig.axes[0].lines if line.get_label() in "ab"} == {
        "C0", "C1"}
    plt.close(fig)
