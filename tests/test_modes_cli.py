"""``gridswarm modes`` and ``gridswarm select --model loop``: output, pin ranking, bad input.

    gridswarm modes SCENARIO [--json] [--plot DIR]
    gridswarm select SCENARIO --model loop (--m M | --rate LAMBDA) [--json]
        |
        +-- stdout: rich tables or one JSON object; bad input: one stderr line, exit 2
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from gridswarm.analysis.loop_modes import step_rates
from gridswarm.analysis.select_cmd import rank_loop
from gridswarm.cli import main as gridswarm
from gridswarm.experiment.scenario import load_scenario


def _run(argv, capsys):
    code = gridswarm(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_modes_json_keys(capsys, tmp_path):
    code, out, _ = _run(["modes", "scenarios/bidram4_pin1.toml", "--json", "--plot",
                         str(tmp_path)], capsys)
    assert code == 0
    d = json.loads(out)
    for key in ("stable", "rate_v", "rate_f", "limited_by", "ts_max", "delay_max",
                "delay_max_plant", "modes"):
        assert key in d
    assert d["stable"] is True and d["ts"] < d["ts_max"]
    assert 0 < d["delay_max_plant"] < d["delay_max"]
    slowest = d["modes"][0]
    assert set(slowest) >= {"z", "rate", "damping", "participation"}
    assert slowest["rate"] == pytest.approx(min(m["rate"] for m in d["modes"]))
    assert all("." in name or name.startswith(("line", "load")) for name in d["limited_by"])
    assert (tmp_path / "modes.png").stat().st_size > 0


def test_modes_table(capsys):
    code, out, _ = _run(["modes", "scenarios/ring5_pin3.toml", "--no-limits"], capsys)
    assert code == 0
    assert "predicted rate v" in out and "frequency limited by" in out


@pytest.mark.parametrize("text, what", [
    ('[run]\nsystem = "ring5"\n[plant]\nmodel = "phasor"\n[control]\npins = [3]\n', "dq model"),
    ('[run]\nsystem = "ring5"\n[control]\npins = [9]\n', "pins"),
])
def test_bad_scenario_one_line_exit_2(tmp_path, capsys, text, what):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    code, out, err = _run(["modes", str(f)], capsys)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and what in err


def test_select_loop_ranks_every_pair(capsys):
    code, out, _ = _run(["select", "scenarios/ring5_pin13.toml", "--model", "loop", "--m", "2",
                         "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert len(d["ranking"]) == 10  # C(5, 2)
    scores = [min(c["rate_v"], c["rate_f"]) for c in d["ranking"]]
    assert scores == sorted(scores, reverse=True)
    assert d["loop"]["pins"] == d["pins"]


@pytest.mark.slow
def test_select_loop_rate_20_names_the_frequency_mode(capsys):
    """lambda* = 20 on ring5: no pin set's frequency gets there; the report says which mode."""
    code, out, _ = _run(["select", "scenarios/ring5_pin13.toml", "--model", "loop", "--rate",
                         "20", "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert d["reached"] is False
    neck = d["bottleneck"]
    assert neck["output"] == "frequency" and neck["rate"] < 20
    assert any(s.endswith((".delta", ".P")) for s in neck["limited_by"])


@pytest.mark.slow
def test_select_loop_bottleneck_is_what_simulate_shows():
    """The best two-pin set's frequency rate, as simulate measures it, is the reported one."""
    exp = load_scenario("scenarios/ring5_pin13.toml")
    best = rank_loop(exp, 2)[0]
    _, rate_f = step_rates(dataclasses.replace(exp, pins=best.pins))
    assert rate_f < 20
    assert best.rate_f == pytest.approx(rate_f, rel=0.10)


def test_select_consensus_stays_default(capsys):
    code, out, _ = _run(["select", "ring5", "--rate", "20", "--method", "paper", "--json"],
                        capsys)
    assert code == 0 and json.loads(out)["pins"] == [2, 4]
