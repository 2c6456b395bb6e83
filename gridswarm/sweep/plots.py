"""PNG plots of a study's results: each metric against each varied key path.

For every metric and every varied key path: one line per combination of the other varied
values, the median over the seeds with the min-max band around it; with exactly two varied key
paths also a heatmap of the median. Values that are not numbers (pin sets) are categories on the
axis, in the order the study gives them. A run whose metric is missing (e.g. a rate of a run that
never settled) is left out of that metric.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gridswarm.files import atomic_file

__all__ = ["plot_study"]


def plot_study(rows: list[dict], varied: tuple[str, ...], metrics: tuple[str, ...],
               out_dir: str | Path) -> list[Path]:
    """Draw ``<metric>_vs_<key>.png`` (and ``<metric>_heatmap.png``) into ``out_dir``.

    Parameters
    ----------
    rows : list of dict
        One per run: the varied key paths, ``seed`` and the metrics (as in ``results.csv``).
    varied : tuple of str
        The study's varied key paths.
    metrics : tuple of str
        The columns to plot.
    out_dir : str or Path
        Created if missing.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for metric in metrics:
        for key in varied:
            others = tuple(k for k in varied if k != key)
            written.append(_lines(rows, key, others, metric, out))
        if len(varied) == 2:
            written.append(_heatmap(rows, varied, metric, out))
    return written


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _numbers(rows: Iterable[dict], metric: str) -> list[float]:
    """The values of ``metric`` in ``rows`` that are numbers (missing ones left out)."""
    return [v for r in rows if (v := _number(r.get(metric))) is not None]


def _axis(rows: list[dict], key: str) -> tuple[list, bool]:
    """The distinct values of ``key`` in study order, and whether they are all numbers."""
    values = list(dict.fromkeys(row.get(key) for row in rows))
    numeric = all(_number(v) is not None for v in values)
    return (sorted(values) if numeric else values), numeric


def _lines(rows, key: str, others: tuple[str, ...], metric: str, out: Path) -> Path:
    xs, numeric = _axis(rows, key)
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in others), []).append(row)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=90)
    for label, group in groups.items():
        pos, med, lo, hi = [], [], [], []
        for k, x in enumerate(xs):
            vals = _numbers((r for r in group if r.get(key) == x), metric)
            if vals:
                pos.append(float(x) if numeric else k)
                med.append(float(np.median(vals)))
                lo.append(min(vals))
                hi.append(max(vals))
        if not pos:
            continue
        name = ", ".join(f"{k}={_text(v)}" for k, v in zip(others, label, strict=True))
        (line,) = ax.plot(pos, med, marker="o", ms=3, label=name or metric)
        ax.fill_between(pos, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    if not numeric:
        ax.set_xticks(range(len(xs)), [_text(x) for x in xs], rotation=30, ha="right")
    ax.set_xlabel(key)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    if others and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out / f"{_safe(metric)}_vs_{_safe(key)}.png")


def _heatmap(rows, varied: tuple[str, ...], metric: str, out: Path) -> Path:
    (kx, ky) = varied
    xs, _ = _axis(rows, kx)
    ys, _ = _axis(rows, ky)
    grid = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            vals = _numbers((r for r in rows if r.get(kx) == x and r.get(ky) == y), metric)
            if vals:
                grid[i, j] = np.median(vals)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=90)
    im = ax.imshow(grid, aspect="auto", origin="lower", cmap="viridis")
    ax.set_xticks(range(len(xs)), [_text(x) for x in xs], rotation=30, ha="right")
    ax.set_yticks(range(len(ys)), [_text(y) for y in ys])
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    fig.colorbar(im, ax=ax, label=f"{metric} (median)")
    fig.tight_layout()
    return _save(fig, out / f"{_safe(metric)}_heatmap.png")


def _save(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG whole or not at all (a full disk leaves no empty image)."""
    try:
        with atomic_file(path) as fh:
            fig.savefig(fh, format="png")
    finally:
        plt.close(fig)
    return path


def _text(value) -> str:
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _safe(name: str) -> str:
    """A key path or a metric as a part of a file name: letters and digits joined by ``_``.

    >>> _safe("link.*.loss"), _safe("control.pins"), _safe("rate_v"), _safe("link.1-2.delay")
    ('link_loss', 'control_pins', 'rate_v', 'link_1_2_delay')
    """
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_") or "x"
