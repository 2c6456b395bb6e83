"""Run the shipped studies and write their tables and figures (``make figures``).

Each study in this folder is swept with ``gridswarm sweep`` into ``recordings/studies/<name>``
(``--resume``: a second call only runs what is missing); the paper's cases are swept with both
engines. The answers (:mod:`gridswarm.sweep.answer_tables`) go to ``docs/figures/tables.md`` (the
tables of README's "Studies and sweeps"), and a few plots are copied to ``docs/figures/``.

Usage: ``.venv/bin/python studies/figures.py [--only NAME ...] [--jobs J]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STUDIES = ROOT / "studies"
OUT = ROOT / "recordings" / "studies"
DOCS = ROOT / "docs" / "figures"

# the paper's figures (Talebi et al., Section V): rates in 1/s and settling times in s
PAPER = {
    ("paper_case1", "[3]"): "rates 14.37 / 11.5",
    ("paper_case1", "[1, 3]"): "rates 26.7 / 26",
    ("paper_case3", "[1]"): "settling 0.51 / 0.36 s",
    ("paper_case3", "[2]"): "settling 0.43 / 0.25 s",
}
PLOTS = {
    "loss": ["rate_v_vs_link._.loss.png", "rate_f_vs_link._.loss.png"],
    "delay_consensus": ["rate_v_vs_link._.delay.png"],
    "pinning": ["rate_v_heatmap.png"],
}


def sweep(name: str, engine: str = "simulate", jobs: int | None = None) -> Path:
    out = OUT / (name if engine == "simulate" else f"{name}-{engine}")
    argv = [sys.executable, "-m", "gridswarm.cli", "sweep", str(STUDIES / f"{name}.toml"),
            "--out", str(out), "--engine", engine, "--json", "--plots"]
    if (out / "results.jsonl").exists():
        argv.append("--resume")
    if jobs:
        argv += ["--jobs", str(jobs)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, check=True, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"{out.name}: {summary['ran']} runs made, {summary['skipped']} already done, "
          f"{summary['failed']} failed, {time.perf_counter() - t0:.0f} s", file=sys.stderr,
          flush=True)
    return out


def loss_section(out: Path) -> str:
    from gridswarm.sweep.answer_tables import loss_table, markdown, rows_of

    table = loss_table(rows_of(out))
    pins = list(table)
    losses = sorted(next(iter(table.values())))
    header = ["loss", *(f"pins {p}: rate v / f" for p in pins)]
    body = []
    for loss in losses:
        cells = [f"{loss:.0%}"]
        for p in pins:
            c = table[p][loss]
            text = f"{_f(c['rate_v'])} / {_f(c['rate_f'])}"
            if c["unsettled"]:
                text += f" ({c['unsettled']}/{c['runs']} never settle)"
            cells.append(text)
        body.append(cells)
    return markdown(header, body)


def delay_section(outs: dict[str, Path]) -> str:
    from gridswarm.sweep.answer_tables import critical_delay, markdown, median, rows_of

    body = []
    for what, (out, key) in outs.items():
        rows = rows_of(out)
        stable, first = critical_delay(rows, key)
        settled = [r[key] for r in rows if r.get("rate_v") is not None]
        duration = rows[0].get("t_end")
        body.append([what, f"{duration:g} s", _ms(stable), _ms(first),
                     _ms(max(settled) if settled else None),
                     _f(median([r for r in rows if r[key] == 0.0], "rate_v"))])
    return markdown(["delayed path", "run", "largest delay inside the relay limits",
                     "smallest delay that leaves them", "largest delay that settles",
                     "rate v without delay"], body)


def delay_rows(out: Path, key: str, predict: bool = False) -> str:
    """One row per delay; with ``predict``, what the pure sampled consensus (no inverter, the
    selector's :func:`selector.sampled.sampled_rate` with the neighbour values
    ``1 + round(delay / ts)`` periods old) gives for the same delay."""
    from gridswarm.experiment.scenario import load_scenario
    from gridswarm.sweep.answer_tables import diverged, markdown, rows_of
    from selector.graphs import builtin
    from selector.sampled import sampled_radius, sampled_rate

    exp = load_scenario(ROOT / "scenarios" / "ring5_pin3.toml")
    g, ts = exp.gains, exp.gains.ts
    rows = sorted(rows_of(out), key=lambda r: r[key])
    body = []
    for r in rows:
        cells = [_ms(r[key]), _f(r["rate_v"]), _f(r["rate_f"]), "yes" if diverged(r) else "no"]
        if predict:
            d = 1 + round(r[key] / ts)
            radius = sampled_radius(builtin("ring5"), exp.pins, g.g, g.c_v, ts, d)
            cells += [f"{radius:.5f}", _f(sampled_rate(builtin("ring5"), exp.pins, g.g, g.c_v,
                                                       ts, d))]
        body.append(cells)
    header = ["delay", "rate v", "rate f", "diverged"]
    if predict:
        header += ["sampled consensus: radius", "its rate"]
    return markdown(header, body)


def cuts_section(outs: dict[str, tuple[Path, object, list[int]]]) -> str:
    from gridswarm.sweep.answer_tables import cut_table, markdown, rows_of

    body = []
    for system, (out, graph, pins) in outs.items():
        table = cut_table(rows_of(out), graph.edges, pins, graph.number_of_nodes())
        agree = sum(t["agree"] for t in table)
        losing = [t for t in table if t["reference_lost"]]
        quiet = [t["max_err_others"] or 0.0 for t in losing if not t["feeds_reached"]]
        feeding = [t["max_err_others"] or 0.0 for t in losing if t["feeds_reached"]]
        least_lost = min((t["max_err_lost"] for t in losing if t["max_err_lost"] is not None),
                         default=None)
        body.append([system, f"DG{pins[0]}", len(table), f"{agree}/{len(table)}", len(losing),
                     _f(least_lost),
                     f"{max(quiet):.2g} ({len(quiet)} sets)" if quiet else "- (0 sets)",
                     f"{max(feeding):.2g} ({len(feeding)} sets)" if feeding else "- (0 sets)"])
    return markdown(["system", "pin", "cut sets (none, singles, pairs)",
                     "reference_lost = reachability", "sets that lose a DG",
                     "smallest final error of a lost DG (V)",
                     "largest error of a reached DG, lost DGs send to none of them (V)",
                     "the same, lost DGs still send to reached ones (V)"], body)


def cut_list(out: Path, graph, pins: list[int]) -> str:
    from gridswarm.sweep.answer_tables import cut_table, markdown, rows_of

    table = cut_table(rows_of(out), graph.edges, pins, graph.number_of_nodes())
    return markdown(["cut", "reference_lost", "predicted", "final error of lost DGs (V)"],
                    [[t["label"], t["reference_lost"], t["predicted"], _f(t["max_err_lost"])]
                     for t in table if t["reference_lost"] or t["predicted"]])


def pinning_section(out: Path) -> str:
    from gridswarm.sweep.answer_tables import markdown, pin_ranking, rows_of
    from selector.graphs import builtin

    rows = rows_of(out)
    ranking = pin_ranking(rows, "rate_v", builtin("ring5"))
    f_rank = {json.dumps(r["pins"]): r for r in pin_ranking(rows, "rate_f", builtin("ring5"))}
    body = []
    for r in ranking:
        fr = f_rank[json.dumps(r["pins"])]
        body.append([", ".join(f"DG{p}" for p in r["pins"]), f"{r['phi']:.4f}",
                     _f(r["rate_v@0"]), r["rank@0"], _f(r["rate_v@0.3"]), r["rank@0.3"],
                     _f(fr["rate_f@0"]), _f(fr["rate_f@0.3"])])
    return markdown(["pins", "phi", "rate v, no loss", "rank", "rate v, 30% loss", "rank",
                     "rate f, no loss", "rate f, 30% loss"], body)


def paper_section(names: list[str]) -> str:
    from gridswarm.sweep.answer_tables import markdown, rows_of

    body = []
    for name in names:
        sim = {r["control.pins"]: r for r in rows_of(OUT / name)}
        swarm = {r["control.pins"]: r for r in rows_of(OUT / f"{name}-swarm")}
        for pins, s in sim.items():
            w = swarm.get(pins, {})
            body.append([name.removeprefix("paper_"), pins, PAPER.get((name, pins), "-"),
                         f"{_f(s['rate_v'])} / {_f(s['rate_f'])}",
                         f"{_f(s['t_settle_v'])} / {_f(s['t_settle_f'])}",
                         f"{_f(w.get('rate_v'))} / {_f(w.get('rate_f'))}",
                         f"{_f(w.get('t_settle_v'))} / {_f(w.get('t_settle_f'))}",
                         "yes" if w and all(w.get(k) == s[k] for k in
                                            ("dg.DG1.final.v_od", "t_settle_v", "rate_f"))
                         else "no"])
    return markdown(["case", "pins", "paper", "simulate rate v / f (1/s)",
                     "simulate t_settle v / f (s)", "swarm rate v / f", "swarm t_settle v / f",
                     "swarm = simulate"], body)


def _f(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def _ms(v) -> str:
    return "-" if v is None else f"{v * 1e3:g} ms"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="only these sections (loss, delay, cuts, "
                    "pinning, paper)")
    ap.add_argument("--jobs", type=int, help="local Dask workers (default: one per core)")
    args = ap.parse_args()
    want = set(args.only or ("loss", "delay", "cuts", "pinning", "paper"))
    from selector.graphs import builtin

    DOCS.mkdir(parents=True, exist_ok=True)
    parts = []
    if "loss" in want:
        parts.append("### Loss\n\n" + loss_section(sweep("loss", jobs=args.jobs)))
    if "delay" in want:
        outs = {"consensus links": (sweep("delay_consensus", jobs=args.jobs), "link.*.delay"),
                "measurement path": (sweep("delay_measurement", jobs=args.jobs),
                                     "link.plant-*.delay")}
        parts.append("### Delay\n\n" + delay_section(outs))
        for what, (out, key) in outs.items():
            parts.append(f"#### Delay on the {what}\n\n"
                         + delay_rows(out, key, predict=what == "consensus links"))
    if "cuts" in want:
        outs = {"ring5": (sweep("cuts_ring5", jobs=args.jobs), builtin("ring5"), [3]),
                "bidram4": (sweep("cuts_bidram4", jobs=args.jobs), builtin("bidram4"), [1])}
        parts.append("### Cuts\n\n" + cuts_section(outs))
        for system, (out, graph, pins) in outs.items():
            parts.append(f"#### Cut sets that lose a DG on {system}\n\n"
                         + cut_list(out, graph, pins))
    if "pinning" in want:
        parts.append("### Pinning under failures\n\n" + pinning_section(sweep("pinning",
                                                                               jobs=args.jobs)))
    if "paper" in want:
        names = ["paper_case1", "paper_case2", "paper_case3"]
        for name in names:
            sweep(name, jobs=args.jobs)
            sweep(name, engine="swarm")
        parts.append("### The paper's cases through the swarm\n\n" + paper_section(names))
    for name, files in PLOTS.items():
        for file in files:
            src = OUT / name / "plots" / file
            if src.exists():
                shutil.copyfile(src, DOCS / f"{name}_{file.replace('._.', '.')}")
    text = "\n\n".join(parts) + "\n"
    (DOCS / ("tables.md" if not args.only else f"tables-{'-'.join(sorted(want))}.md")
     ).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
