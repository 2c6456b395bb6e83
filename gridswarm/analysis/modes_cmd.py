"""``gridswarm modes``: eigenvalue analysis of the whole sampled closed loop, on the command line.

Loads a scenario, finds its operating point (:mod:`gridswarm.analysis.sampled_loop`), its modes and
predicted rates (:mod:`gridswarm.analysis.loop_modes`) and its stability limits
(:mod:`gridswarm.analysis.limits`), and prints them as a table or one JSON object; ``--plot`` draws
the eigenvalues.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gridswarm.analysis.limits import Limits, limits
from gridswarm.analysis.loop_modes import BAND, Analysis, analyse
from gridswarm.analysis.sampled_loop import operating_point
from gridswarm.exceptions import UsageError
from gridswarm.experiment.scenario import Experiment, load_scenario
from gridswarm.files import atomic_file

__all__ = [
    "ModesConfig",
    "main",
    "register",
    "to_dict",
]

_N_SLOW = 8  # modes listed with their participations in the table


@dataclass(frozen=True)
class ModesConfig:
    """What ``gridswarm modes`` was asked.

    Attributes
    ----------
    scenario : str
        Scenario file.
    json : bool
        Print one JSON object.
    plot : str or None
        Folder for ``modes.png`` (the eigenvalues in the z-plane and as rates).
    all_modes : bool
        List every mode in the table (default: the slowest).
    no_limits : bool
        Skip the limit searches.
    mode : {"lockstep", "realtime"} or None
        The time mode whose loop the table shows (default the scenario's ``[run] mode``);
        realtime adds one period of actuation delay
        (:class:`gridswarm.analysis.sampled_loop.LoopSpec`). The limits (``ts_max``, ``delay_max``)
        are given for both modes.
    """

    scenario: str
    json: bool = False
    plot: str | None = None
    all_modes: bool = False
    no_limits: bool = False
    mode: str | None = None


ACT_TICKS = {"lockstep": 0, "realtime": 1}
"""Ticks of actuation delay of each time mode."""


def main(cfg: ModesConfig, out=None) -> dict:
    """Analyse a scenario and print the result; returns the JSON-ready dict."""
    stream = out if out is not None else sys.stdout
    exp = load_scenario(cfg.scenario)
    mode = cfg.mode or exp.scenario.run.mode
    if mode not in ACT_TICKS:
        raise UsageError(f"--mode {mode!r}: expected lockstep or realtime")
    point = operating_point(exp)
    ana = analyse(exp, point=point, act_ticks=ACT_TICKS[mode])
    per_mode = {} if cfg.no_limits else {m: limits(exp, point, act_ticks=a)
                                         for m, a in ACT_TICKS.items()}
    lim = per_mode.get(mode)
    result = to_dict(exp, ana, lim)
    result["mode"] = mode
    if per_mode:
        result["by_mode"] = {m: {"ts_max": li.ts_max, "delay_max": li.delay_max,
                                 "delay_max_plant": li.delay_max_plant, "notes": li.notes}
                             for m, li in per_mode.items()}
    if cfg.plot:
        _plot(ana, Path(cfg.plot))
    if cfg.json:
        stream.write(json.dumps(result, allow_nan=False) + "\n")
    else:
        _render(exp, ana, lim, stream, cfg.all_modes, mode)
        for m, li in per_mode.items():
            if m != mode:
                stream.write(f"{m}: ts_max {_ms(li.ts_max)}, delay_max {_ms(li.delay_max)}\n")
    return result


def to_dict(exp: Experiment, ana: Analysis, lim: Limits | None) -> dict:
    """The ``--json`` object."""
    out = {
        "scenario": _src(exp), "pins": list(exp.pins), "ts": ana.ts, "stable": ana.stable,
        "radius": ana.radius, "rate_v": ana.rate_v, "rate_f": ana.rate_f,
        "limited_by": ana.limited_by, "limited_by_v": ana.limited_by_v,
        "limited_by_f": ana.limited_by_f, "n_states": ana.n_states,
        "ts_max": None, "delay_max": None, "delay_max_plant": None, "gain_max": None,
        "modes": [m.to_dict() for m in ana.modes if m.rate < 1e4 or m.obs_v >= BAND],
        "notes": list(ana.notes),
    }
    if lim is not None:
        out.update(ts_max=lim.ts_max, delay_max=lim.delay_max,
                   delay_max_plant=lim.delay_max_plant, gain_max=lim.gain_max,
                   searched=lim.searched, limit_notes=lim.notes)
    return out


def register(subparsers) -> None:
    """Add ``gridswarm modes``."""
    p = subparsers.add_parser("modes", help="eigenvalues of the sampled closed loop, limits")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write modes.png into DIR")
    p.add_argument("--all", action="store_true", help="list every mode")
    p.add_argument("--no-limits", action="store_true", help="skip the limit searches")
    p.add_argument("--mode", choices=tuple(ACT_TICKS),
                   help="time mode of the loop (default [run] mode); realtime adds one period "
                        "of actuation delay")  # fmt: skip
    p.set_defaults(func=_run)


def _render(exp: Experiment, ana: Analysis, lim: Limits | None, stream, all_modes: bool,
            mode: str = "lockstep") -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(file=stream, highlight=False, soft_wrap=False)
    pins = ", ".join(f"DG{p}" for p in exp.pins) or "none"
    t = Table(title=f"modes of {_src(exp)} (pins {pins}, ts {ana.ts * 1e3:g} ms, {mode}, "
                    f"{ana.n_states} states)")
    for col in ("|z|", "rate 1/s", "f Hz", "damping", "obs v", "obs f", "participation"):
        t.add_column(col, justify="left" if col == "participation" else "right")
    shown = ana.modes if all_modes else [m for m in ana.modes if m.rate < 1e4][:_N_SLOW]
    for m in shown:
        t.add_row(f"{abs(m.z):.5f}", _f(m.rate), f"{m.freq_hz:.1f}", f"{m.damping:.3f}",
                  f"{m.obs_v:.2g}", f"{m.obs_f:.2g}",
                  ", ".join(f"{k} {v:.2f}" for k, v in list(m.participation.items())[:4]))
    console.print(t)
    rates = (f"predicted rate v {_f(ana.rate_v)} 1/s, f {_f(ana.rate_f)} 1/s" if ana.stable
             else "no rate (the response grows)")
    console.print(f"stable: {'yes' if ana.stable else 'NO'} (spectral radius {ana.radius:.6g}); "
                  f"{rates}")
    console.print(f"voltage limited by: {', '.join(ana.limited_by_v[:4]) or '-'}")
    console.print(f"frequency limited by: {', '.join(ana.limited_by_f[:4]) or '-'}")
    if lim is not None:
        console.print(
            f"limits: ts_max {_ms(lim.ts_max)}, delay_max {_ms(lim.delay_max)} (consensus "
            f"links), delay_max_plant {_ms(lim.delay_max_plant)} (measurement path); "
            + ", ".join(f"{k} <= {_f(v)}" for k, v in lim.gain_max.items()))
        for key, why in lim.notes.items():
            console.print(f"{key} limit not found: {why}", soft_wrap=True)
    for note in ana.notes:
        console.print(f"note: {note}", soft_wrap=True)


def _f(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.4g}"


def _ms(x: float | None) -> str:
    return "none found" if x is None else f"{x * 1e3:.4g} ms"


def _plot(ana: Analysis, folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    z = np.array([m.z for m in ana.modes])
    z = np.concatenate((z, z.conj()))
    th = np.linspace(0, 2 * np.pi, 400)
    ax1.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    ax1.plot(z.real, z.imag, "x")
    ax1.set_aspect("equal")
    ax1.set_title("eigenvalues z of the sampled loop")
    ax1.set_xlabel("Re z")
    ax1.set_ylabel("Im z")
    slow = [m for m in ana.modes if m.rate < 2e3]
    ax2.scatter([-m.rate for m in slow], [m.freq_hz for m in slow],
                c=[max(m.obs_v, m.obs_f) for m in slow], cmap="viridis", vmin=0, vmax=1)
    ax2.set_xlabel("Re s = ln|z| / ts (1/s)")
    ax2.set_ylabel("frequency (Hz)")
    ax2.set_title("slow modes (colour: observed share)")
    fig.tight_layout()
    try:
        with atomic_file(folder / "modes.png") as fh:  # a full disk leaves no partial image
            fig.savefig(fh, format="png", dpi=110)
    finally:
        plt.close(fig)


def _run(args: argparse.Namespace) -> int:
    main(ModesConfig(args.scenario, args.json, args.plot, args.all, args.no_limits, args.mode))
    return 0


def _src(exp: Experiment) -> str:
    return str(exp.path) if exp.path else "<scenario>"
