"""The answers of the shipped studies (``studies/``), computed from their result rows.

Each function takes the rows of a sweep (``results.parquet`` as dicts, :func:`rows_of`) and
returns the figures a table of README is made of; :func:`markdown` renders a table. The same
functions check the claims on shortened studies in the tests, so that README states what the
code computes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

__all__ = [
    "critical_delay",
    "cut_table",
    "diverged",
    "loss_table",
    "markdown",
    "median",
    "pin_ranking",
    "rows_of",
]


def rows_of(out: str | Path) -> list[dict]:
    """The rows of a finished sweep in ``out`` (its ``results.parquet``), failed runs left out."""
    import pyarrow.parquet as pq

    rows = pq.read_table(Path(out) / "results.parquet").to_pylist()
    return [r for r in rows if not r.get("error")]


def median(rows: Iterable[dict], metric: str) -> float | None:
    """Median of a metric over rows, ignoring runs where it is missing; None if all are.

    >>> median([{"rate_v": 1.0}, {"rate_v": None}, {"rate_v": 3.0}], "rate_v")
    2.0
    """
    vals = [r[metric] for r in rows if isinstance(r.get(metric), int | float)
            and math.isfinite(r[metric])]
    return float(np.median(vals)) if vals else None


def diverged(row: dict) -> bool:
    """A run diverged: it left the relay limits (0.88-1.1 p.u., 295.3-317.3 rad/s).

    >>> diverged({"n_relay_violations": 2}), diverged({"n_relay_violations": 0})
    (True, False)
    """
    return bool(row.get("n_relay_violations"))


def loss_table(rows: list[dict]) -> dict[str, dict[float, dict]]:
    """Per pin set and loss: median ``rate_v``, ``rate_f`` and the runs that never settled.

    Returns ``{pins: {loss: {"rate_v", "rate_f", "unsettled", "runs"}}}`` (pins as JSON text).
    """
    table: dict[str, dict[float, dict]] = {}
    for pins in dict.fromkeys(r["control.pins"] for r in rows):
        table[pins] = {}
        for loss in sorted({r["link.*.loss"] for r in rows}):
            group = [r for r in rows if r["control.pins"] == pins and r["link.*.loss"] == loss]
            table[pins][loss] = {
                "rate_v": median(group, "rate_v"),
                "rate_f": median(group, "rate_f"),
                "unsettled": sum(r.get("rate_v") is None or r.get("rate_f") is None
                                 for r in group),
                "runs": len(group),
            }
    return table


def critical_delay(rows: list[dict], key: str) -> tuple[float | None, float | None]:
    """(largest delay that stays inside the relay limits below every diverging one, smallest
    delay that diverges); None where the study has no such run.

    >>> critical_delay([{"d": 0.0, "n_relay_violations": 0}, {"d": 0.004,
    ...                 "n_relay_violations": 0}, {"d": 0.006, "n_relay_violations": 3}], "d")
    (0.004, 0.006)
    """
    ordered = sorted(rows, key=lambda r: r[key])
    first = next((r[key] for r in ordered if diverged(r)), None)
    stable = [r[key] for r in ordered if not diverged(r) and (first is None or r[key] < first)]
    return (stable[-1] if stable else None), first


def cut_table(rows: list[dict], edges: Iterable[tuple[int, int]], pins: Iterable[int],
              n_dg: int) -> list[dict]:
    """Per cut set: the DGs predicted to lose the reference and those the run reports.

    The prediction is the selector's reachability on the graph less the cut links
    (:func:`selector.graphs.reachable_from`), computed here from the study's own cut lists;
    the run's ``reference_lost`` comes from its report. Also the largest final voltage error
    of the DGs that lost the reference and of the others, and ``feeds_reached``: whether a DG
    that lost the reference still sends to one that did not (over a link not cut).
    """
    from selector.graphs import from_links, reachable_from

    edges = sorted(edges)
    pins = list(pins)
    out = []
    for row in rows:
        cut = {tuple(int(x) for x in name.split(".")[1].split("-"))
               for name, value in row.items()
               if name.startswith("link.") and name.endswith(".cut") and value}
        kept = [e for e in edges if e not in cut]
        predicted = sorted(set(range(1, n_dg + 1)) - reachable_from(from_links(kept, n_dg), pins))
        lost = json.loads(row["reference_lost"]) if row.get("reference_lost") else []
        err = {dg: row.get(f"reference_error.DG{dg}.v") for dg in range(1, n_dg + 1)}
        lost_err = [e for d in lost if (e := err[d]) is not None]
        other_err = [e for d, e in err.items() if d not in lost and e is not None]
        feeds = any(j in lost and i not in lost for j, i in kept)
        out.append({
            "label": row.get("label"),
            "feeds_reached": feeds,
            "predicted": predicted,
            "reference_lost": lost,
            "agree": predicted == sorted(lost),
            "max_err_lost": max(lost_err) if lost_err else None,
            "max_err_others": max(other_err) if other_err else None,
        })
    return out


def pin_ranking(rows: list[dict], metric: str, graph, g: float = 0.2) -> list[dict]:
    """Per pin set: phi (the selector's), and the median ``metric`` and its rank at each loss.

    Rank 1 is the fastest; a pin set whose runs never settle ranks last.
    """
    from selector.spectral import phi

    losses = sorted({r["link.*.loss"] for r in rows})
    sets = list(dict.fromkeys(r["control.pins"] for r in rows))
    table = {s: {"pins": json.loads(s), "phi": phi(graph, json.loads(s), g=g)} for s in sets}
    for loss in losses:
        values = {s: median([r for r in rows if r["control.pins"] == s
                             and r["link.*.loss"] == loss], metric) for s in sets}
        order = sorted(sets, key=lambda s: -(v if (v := values[s]) is not None else -1.0))
        for rank, s in enumerate(order, start=1):
            table[s][f"{metric}@{loss:g}"] = values[s]
            table[s][f"rank@{loss:g}"] = rank
    return sorted(table.values(), key=lambda d: d[f"rank@{losses[0]:g}"])


def markdown(header: list[str], rows: list[list]) -> str:
    """A markdown table; floats with 3 significant figures, None as ``-``.

    >>> print(markdown(["a", "b"], [[1.23456, None]]))
    | a | b |
    |---|---|
    | 1.23 | - |
    """
    def cell(v) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
