"""PNG plots of runs: voltage, frequency, P and Q of every DG against time.

Relay limits are drawn as dashed lines, islanding (t = 0) and every event of the run
(:func:`gridswarm.experiment.events.run_events`) as a labelled vertical line. Messages dropped and
delayed on the links are a thin strip of counts per 10 ms under the axes, read from the receivers'
per-link summaries (``drops`` / ``delays`` events), never one mark per message. A tripped DG's
samples from its trip on are not drawn, so they never set the y-range. One run draws a line
per DG; several runs (a comparison, ``gridswarm report A B ...``) draw each run in its own
colour over the same axes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from bus.link_intake import WINDOW_S
from gridswarm.experiment.events import event_label, run_events
from gridswarm.experiment.metrics import RELAY_OMEGA, RELAY_V_PU, Trajectory
from gridswarm.files import atomic_file

__all__ = ["PANELS", "figure", "link_counts", "plot_runs"]

PANELS = ("voltage", "frequency", "active_power", "reactive_power")
"""The PNG files written, one per panel, as ``<panel>.png``."""

_FIELDS = {
    "voltage": ("v_od", "v_od (V)"),
    "frequency": ("omega", "omega (rad/s)"),
    "active_power": ("p", "P (W)"),
    "reactive_power": ("q", "Q (var)"),
}


def plot_runs(runs: list[tuple[str, Trajectory]], out_dir: str | Path) -> list[Path]:
    """Draw one PNG per panel for one run or several runs overlaid.

    Parameters
    ----------
    runs : list of (label, Trajectory)
        One entry per run; with one run the legend names the DGs.
    out_dir : str or Path
        Folder for ``voltage.png``, ``frequency.png``, ``active_power.png``,
        ``reactive_power.png`` (created if missing).

    Returns
    -------
    list of Path
        The files written: every panel, or none (an error removes those already written).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    try:
        for panel in PANELS:
            fig = figure(panel, runs)
            path = out / f"{panel}.png"
            try:
                with atomic_file(path) as fh:  # a full disk leaves no half image under the name
                    fig.savefig(fh, format="png")
            finally:
                plt.close(fig)
            written.append(path)
    except BaseException:  # all the panels or none
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return written


def figure(panel: str, runs: list[tuple[str, Trajectory]]) -> Figure:
    """The figure of one panel (one of :data:`PANELS`) for one run or several overlaid.

    Its first axes hold the curves, the relay limits and the events; a second, thin one under
    them the drop and delay counts per 10 ms, when any run has some.
    """
    attr, ylabel = _FIELDS[panel]
    strips = [link_counts(traj) for _, traj in runs]
    if any(s[0].size for s in strips):
        fig, (ax, strip) = plt.subplots(
            2, 1, figsize=(8, 4.6), dpi=100, sharex=True, layout="constrained",
            gridspec_kw={"height_ratios": [6, 1]},
        )  # fmt: skip
    else:
        fig, ax = plt.subplots(figsize=(8, 4), dpi=100, layout="constrained")
        strip = None
    for k, (label, traj) in enumerate(runs):
        values = np.where(traj.alive(), getattr(traj, attr), np.nan)  # tripped: not drawn
        colour = f"C{k}" if len(runs) > 1 else None
        for i in range(traj.n_dg):
            name = f"DG{i + 1}" if len(runs) == 1 else (label if i == 0 else None)
            ax.plot(traj.t, values[:, i], lw=1.0, color=colour, label=name)
    _limits(ax, panel, runs[0][1])
    _events(ax, runs[0][1])
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if strip is not None:
        _strip(strip, runs, strips)
    (strip or ax).set_xlabel("t (s) after islanding")
    return fig


def link_counts(traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Messages dropped and delayed per 10 ms window, from a run's per-link summaries.

    Returns ``(t, dropped, delayed)``: the end of each window that had any (s, ascending) and
    the counts summed over the links.

    >>> from bus import messages as bm
    >>> ev = bm.Event(run="r", tick=20, t=0.02, sender="agent/dg3", kind="drops", link="2->3",
    ...               value=4.0)
    >>> x = np.zeros((1, 3))
    >>> traj = Trajectory(t=np.zeros(1), v_od=x, omega=x, p=x, q=x, mp=np.ones(3), events=(ev,))
    >>> [a.tolist() for a in link_counts(traj)]
    [[0.02], [4.0], [0.0]]
    """
    drops: dict[float, float] = {}
    delays: dict[float, float] = {}
    for ev in traj.events:
        into = drops if ev.kind == "drops" else delays if ev.kind == "delays" else None
        if into is not None and ev.value is not None:
            into[ev.t] = into.get(ev.t, 0.0) + ev.value
    t = np.array(sorted(drops.keys() | delays.keys()), dtype=float)
    return (t, np.array([drops.get(x, 0.0) for x in t]),
            np.array([delays.get(x, 0.0) for x in t]))


def _strip(ax, runs: list[tuple[str, Trajectory]], strips: list) -> None:
    """Counts per 10 ms window as thin bars ending at each window's end."""
    for k, ((_label, _traj), (t, dropped, delayed)) in enumerate(zip(runs, strips, strict=True)):
        if not t.size:
            continue
        first = k == 0
        ax.bar(t, dropped, width=-WINDOW_S, align="edge", color="red" if len(runs) == 1
               else f"C{k}", alpha=0.7, label="dropped" if first else None)
        ax.bar(t, delayed, width=-WINDOW_S, align="edge", bottom=dropped, color="orange",
               alpha=0.5, label="delayed" if first else None)
    ax.set_ylabel("per 10 ms", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=6, ncol=2)


def _limits(ax, panel: str, traj: Trajectory) -> None:
    if panel not in ("voltage", "frequency"):
        return
    ref = traj.v_ref if panel == "voltage" else traj.omega_ref
    limits = tuple(x * traj.v_ref for x in RELAY_V_PU) if panel == "voltage" else RELAY_OMEGA
    ax.axhline(ref, ls=":", color="k", lw=0.8)
    lo, hi = ax.get_ylim()
    shown = [x for x in limits if lo <= x <= hi]
    for limit in shown:
        ax.axhline(limit, ls="--", color="red", lw=0.8)
    if len(shown) < len(limits):  # keep the curves readable; say where the limits are
        ax.text(
            0.01, 0.02, f"relay limits {limits[0]:.1f}-{limits[1]:.1f} (outside the view)",
            transform=ax.transAxes, fontsize=7, color="red",
        )


def _events(ax, traj: Trajectory) -> None:
    """Each event of the run as a vertical line labelled at the top of the axes."""
    ax.axvline(0.0, color="grey", lw=0.8)
    labels: dict[float, list[str]] = {}
    for ev in run_events(traj.events)[1:]:
        labels.setdefault(ev["t"], []).append(event_label(ev))
    for t, what in sorted(labels.items()):
        ax.axvline(t, color="purple", ls="-.", lw=0.8)
        text = ", ".join(what[:3]) + (f" +{len(what) - 3}" if len(what) > 3 else "")
        ax.text(t, 1.0, " " + text, transform=ax.get_xaxis_transform(), rotation=90,
                va="top", ha="left", fontsize=6, color="purple")
