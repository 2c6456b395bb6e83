"""PNG plots of runs: voltage, frequency, P and Q of every DG against time.

Relay limits are drawn as dashed lines, islanding (t = 0) and every event as vertical lines. One
run draws a line per DG; several runs (a comparison) draw each run in its own colour.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from swarm.report import RELAY_OMEGA, RELAY_V_PU, Trajectory

__all__ = ["PANELS", "plot_runs"]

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
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for panel in PANELS:
        attr, ylabel = _FIELDS[panel]
        fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
        for k, (label, traj) in enumerate(runs):
            values = getattr(traj, attr)
            colour = f"C{k}" if len(runs) > 1 else None
            for i in range(traj.n_dg):
                name = f"DG{i + 1}" if len(runs) == 1 else (label if i == 0 else None)
                ax.plot(traj.t, values[:, i], lw=1.0, color=colour, label=name)
        _marks(ax, panel, runs)
        ax.set_xlabel("t (s) after islanding")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        path = out / f"{panel}.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def _marks(ax, panel: str, runs: list[tuple[str, Trajectory]]) -> None:
    traj = runs[0][1]
    if panel in ("voltage", "frequency"):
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
    ax.axvline(0.0, color="grey", lw=0.8)
    for t, _text in traj.events:
        ax.axvline(t, color="purple", ls="-.", lw=0.8)
