"""``gridswarm select --model loop`` given a rate that is no rate, or a loop no pin set steadies.

    select SCENARIO --model loop --rate -1 | 0 | nan | inf [--json]
        -> one line "rate must be a positive number of 1/s", exit 2 (as --model consensus)
    select UNSTABLE --model loop --m 2 | --rate 20 [--json]
        -> "no answer: no set of ... pin(s) makes the loop stable", exit 1 (NO_ANSWER);
           --json: "pins": null, never an unstable set named as the choice

UNSTABLE is the paper's Case 3 with c_v = c_w = 1e9: every pin set's loop grows.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gridswarm.analysis.select_cmd import NO_ANSWER
from gridswarm.cli import main as gridswarm
from selector.sampled import sampled_rate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def unstable(tmp_path_factory) -> Path:
    text = (ROOT / "scenarios" / "bidram4_pin1.toml").read_text()
    path = tmp_path_factory.mktemp("sc") / "c1e9.toml"
    path.write_text(text.replace("pins = [1]", "pins = [1]\nc_v = 1e9\nc_w = 1e9"))
    return path


@pytest.mark.parametrize("rate", ["-1", "0", "nan", "inf", "-inf"])
@pytest.mark.parametrize("model", ["loop", "consensus"])
@pytest.mark.parametrize("as_json", [[], ["--json"]])
def test_a_rate_that_is_no_rate_is_refused_alike(capsys, rate, model, as_json):
    graph = "scenarios/bidram4_pin1.toml" if model == "loop" else "bidram4"
    code = gridswarm(["select", graph, "--model", model, f"--rate={rate}", *as_json])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "rate must be a positive number of 1/s" in err


def test_no_stable_set_of_m_is_no_answer(capsys, unstable):
    code = gridswarm(["select", str(unstable), "--model", "loop", "--m", "2", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == NO_ANSWER == 1
    assert d["pins"] is None and "no set of 2 pin(s) makes the loop stable" in d["text"]
    assert len(d["ranking"]) == 6 and not any(c["stable"] for c in d["ranking"])
    assert all(c["rate_v"] is None and c["rate_f"] is None for c in d["ranking"])
    code = gridswarm(["select", str(unstable), "--model", "loop", "--m", "2"])
    out = capsys.readouterr().out
    assert code == 1 and "chosen:" not in out
    assert [ln for ln in out.splitlines() if ln.startswith("no answer: ")]


def test_a_rate_on_an_unstable_loop_is_no_answer(capsys, unstable):
    """It ended in a TypeError (the bottleneck formatted a rate of None)."""
    code = gridswarm(["select", str(unstable), "--model", "loop", "--rate", "20", "--json"])
    out, err = capsys.readouterr()
    assert code == 1 and err == ""
    d = json.loads(out)
    assert d["pins"] is None and d["reached"] is False and "bottleneck" not in d
    assert "makes the loop stable" in d["text"]


def test_the_sampled_consensus_has_no_rate_when_unstable():
    from selector.graphs import builtin

    ring = builtin("ring5")
    assert sampled_rate(ring, [3], 0.2, 400.0, 5e-4, d=1) > 0
    assert sampled_rate(ring, [3], 0.2, 400.0, 2e-3, d=1) is None  # radius > 1
