"""The claims README makes from the shipped studies, checked on shortened versions of them.

    studies/<name>.toml --(fewer values and seeds)--> gridswarm sweep -->
    gridswarm.sweep.answer_tables --> claim

Each test takes the shipped study file, keeps its base and key paths, cuts the grid down to the
values a claim is about, sweeps it with the simulate engine and checks the claim with the same
functions that make README's tables.
"""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from gridswarm.sweep.answer_tables import (
    critical_delay,
    cut_table,
    loss_table,
    pin_ranking,
    rows_of,
)
from selector.graphs import builtin
from selector.sampled import sampled_radius, sampled_rate

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"

import gridswarm.experiment.metrics  # noqa: E402

pytestmark = [
    pytest.mark.slow,
    pytest.mark.processes,
    pytest.mark.skipif(not hasattr(gridswarm.experiment.metrics, "reference_lost"),
                       reason="needs simulate's link impairments and reference_lost"),
]


def _shortened(tmp_path: Path, name: str, **changes) -> Path:
    """The shipped study ``name`` with ``changes`` (``grid``, ``point``, ``repeat``) applied."""
    doc = tomllib.loads((STUDIES / f"{name}.toml").read_text())
    doc["base"] = str((STUDIES / doc["base"]).resolve())
    doc.update(changes)
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def _sweep(study: Path, out: Path) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "sweep", str(study), "--out", str(out), "--json",
         "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=900, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["failed"] == 0
    return rows_of(out)


def test_loss_slows_convergence_and_two_pins_stay_faster(tmp_path):
    study = _shortened(tmp_path, "loss", repeat=2,
                       grid={"control.pins": [[3], [1, 3]], "link.*.loss": [0.0, 0.5]})
    table = loss_table(_sweep(study, tmp_path / "out"))
    for pins in ("[3]", "[1, 3]"):
        assert table[pins][0.5]["rate_v"] < table[pins][0.0]["rate_v"], pins
    for loss in (0.0, 0.5):
        assert table["[1, 3]"][loss]["rate_v"] > table["[3]"][loss]["rate_v"], loss


def test_critical_delay_on_the_consensus_links_is_the_inverters_share(tmp_path):
    study = _shortened(tmp_path, "delay_consensus", grid={"link.*.delay": [0.002, 0.006, 0.008]})
    rows = _sweep(study, tmp_path / "out")
    assert critical_delay(rows, "link.*.delay") == (0.006, 0.008)
    # the pure sampled consensus is still stable at 8 ms, and its rate is the measured one
    # within 10% where the loop settles
    graph, ts = builtin("ring5"), 5e-4
    for row in rows:
        d = 1 + round(row["link.*.delay"] / ts)
        assert sampled_radius(graph, [3], 0.2, 400.0, ts, d) < 1.0
        if row["rate_v"] is not None:
            predicted = sampled_rate(graph, [3], 0.2, 400.0, ts, d)
            assert abs(row["rate_v"] - predicted) < 0.1 * row["rate_v"], row["link.*.delay"]


def test_critical_delay_on_the_measurement_path(tmp_path):
    study = _shortened(tmp_path, "delay_measurement",
                       grid={"link.plant-*.delay": [0.0005, 0.001], "run.duration": [0.1]})
    rows = _sweep(study, tmp_path / "out")
    assert critical_delay(rows, "link.plant-*.delay") == (0.0005, 0.001)


def test_cuts_lose_the_reference_exactly_where_reachability_says(tmp_path):
    points = [{"label": "none"},
              {"label": "2-1", "link.2-1.cut": [[0.0, 10.0]]},
              {"label": "3-2", "link.3-2.cut": [[0.0, 10.0]]},
              {"label": "1-5 4-5", "link.1-5.cut": [[0.0, 10.0]], "link.4-5.cut": [[0.0, 10.0]]},
              {"label": "1-2", "link.1-2.cut": [[0.0, 10.0]]}]
    study = _shortened(tmp_path, "cuts_ring5", point=points)
    graph = builtin("ring5")
    table = cut_table(_sweep(study, tmp_path / "out"), graph.edges, [3], 5)
    by_label = {t["label"]: t for t in table}
    assert all(t["agree"] for t in table), table
    assert by_label["none"]["reference_lost"] == [] and by_label["1-2"]["reference_lost"] == []
    assert by_label["2-1"]["reference_lost"] == [1]
    assert by_label["3-2"]["reference_lost"] == [1, 2]
    assert by_label["1-5 4-5"]["reference_lost"] == [5]
    # DG5 sends to nobody: cut off, it alone leaves the reference (3.6 V against under 0.01 V)
    five = by_label["1-5 4-5"]
    assert five["max_err_lost"] > 100 * five["max_err_others"], five
    # DG1 still sends to DG2: the DGs that hear it are pulled off the reference as well
    assert by_label["2-1"]["max_err_others"] > 1.0, by_label["2-1"]
    assert by_label["none"]["max_err_others"] < 0.01


def test_pin_sets_ranked_with_and_without_loss(tmp_path):
    study = _shortened(tmp_path, "pinning", repeat=2,
                       grid={"control.pins": [[1], [3], [1, 3], [4, 5]],
                             "link.*.loss": [0.0, 0.3]})
    ranking = pin_ranking(_sweep(study, tmp_path / "out"), "rate_v", builtin("ring5"))
    best = {loss: next(r["pins"] for r in ranking if r[f"rank@{loss}"] == 1)
            for loss in ("0", "0.3")}
    assert best["0"] == best["0.3"] == [1, 3]
