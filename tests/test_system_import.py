"""Real networks from pandapower: import, the shipped feeder, and the check against runpp.

    pandapower.networks.create_...()  --gridswarm system import-->  feeder.toml
         |                                                             |
         | (rebuilt from [source])                                     | simulate, settle
         v                                                             v
    runpp: slack at DG1's bus, other DGs P/Q  <--- compare --->  V at every bus, DG1's P, Q

    village_2 (synthetic LV):  MV ==trafo== busbar --- ... 73 buses, 15 DGs (its sgens)
    CIGRE LV residential:      MV ==trafo== R0 - R1 - ... 18 buses, 5 DGs named

The check must pass on the shipped feeder and on a second family, and must fail when the two
sides do not model the same thing (a load off by 5 %, the node resistor left out).
"""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gridswarm.cli import main

pytest.importorskip("pandapower")

from gridswarm.experiment import grid_cmd
from gridswarm.experiment.scenario import load_scenario
from plant import pp_check, pp_import
from plant.exceptions import ModelError
from plant.sysfile import decode_system

ROOT = Path(__file__).resolve().parents[1]
FEEDER = ROOT / "scenarios" / "systems" / "village2.toml"
SCENARIO = ROOT / "scenarios" / "village2_pin1.toml"
CIGRE_DGS = ["Bus R11", "Bus R15", "Bus R16", "Bus R17", "Bus R18"]


@pytest.fixture(scope="module")
def village2():
    """The shipped scenario settled once: (experiment, settled state, how it was reached)."""
    exp = load_scenario(SCENARIO)
    state, info = grid_cmd.settle(exp)
    yield exp, state, info


def _net_and_sources(path: Path):
    spec = decode_system(path.read_bytes())
    assert spec.source is not None
    src = pp_import.Source(network=spec.source.network, args=dict(spec.source.args))
    sources = [list(b.source) for b in sorted(spec.bus, key=lambda b: b.id)]
    return pp_import.load_network(src), sources


def test_shipped_feeder_is_what_import_makes(tmp_path):
    out = tmp_path / "village2.toml"
    assert main(["system", "import", "synthetic_voltage_control_lv_network", "--arg",
                 "network_class=village_2", "--dg-type", "mixed", "-o", str(out)]) == 0

    def body(p: Path) -> list[str]:  # the pandapower version may differ
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("version = ")]

    assert body(out) == body(FEEDER)
    spec = decode_system(out.read_bytes())
    assert spec.source is not None and spec.source.vn_kv == 0.4
    assert any("constant impedance" in a for a in spec.source.assumptions)
    assert len(spec.dg) == 15 and len(spec.bus) == 73
    assert all(b.x is not None for b in spec.bus)  # the geometric graph has coordinates


def test_cut_prunes_other_feeders_and_fuses_switches():
    net = pp_import.load_network(pp_import.Source("cigre_network_lv"))
    c = pp_import.cut(net, CIGRE_DGS)
    names = {b.name for b in c.buses}
    assert len(c.buses) == 18
    assert not any(n.startswith(("Bus I", "Bus C")) for n in names)  # the other two feeders
    assert len(c.dg_bus) == 5
    # every line's R and L as the source states them
    by = c.bus_of()
    ln = net.line
    for k in ln.index:
        a, b = int(ln.from_bus.at[k]), int(ln.to_bus.at[k])
        if a in by and b in by and by[a] != by[b]:
            want_r = ln.r_ohm_per_km.at[k] * ln.length_km.at[k] / ln.parallel.at[k]
            hit = [x for x in c.lines if {x[0], x[1]} == {by[a], by[b]}]
            assert hit and math.isclose(hit[0][2], want_r, rel_tol=1e-12)


@pytest.mark.parametrize(("argv", "needle"), [
    (["no_such_net"], "unknown network 'no_such_net'"),
    (["cigre_network_lv", "--dg-bus", "Bus X9"], "--dg-bus 'Bus X9': no bus"),
    (["kerber_dorfnetz"], "no static generator in service"),
    (["cigre_network_lv", "--dg-bus", "Bus R11", "--dg-bus", "Bus I2"], "2 islands"),
    (["synthetic_voltage_control_lv_network", "--arg", "colour=1"], "colour"),
])
def test_bad_import_is_one_line_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "x.toml"
    assert main(["system", "import", *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_json_that_is_not_a_network_and_a_net_with_nothing_left(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"bus": [1, 2]}))
    assert main(["system", "import", str(bad), "-o", str(tmp_path / "x.toml")]) == 2
    assert "not a pandapower network" in capsys.readouterr().err
    import pandapower as pp

    net = pp_import.load_network(pp_import.Source("synthetic_voltage_control_lv_network"))
    net.ext_grid["in_service"] = False  # nothing is supplied: nothing is left
    saved = tmp_path / "dead.json"
    pp.to_json(net, str(saved))
    assert main(["system", "import", str(saved), "-o", str(tmp_path / "y.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "not supplied" in err and len(err.splitlines()) == 1


def test_without_pandapower_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "pandapower", None)  # import pandapower -> ImportError
    with pytest.raises(ModelError, match="pandapower is not installed"):
        pp_import.require()
    assert main(["system", "check", str(FEEDER)]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_shipped_scenario_settles(village2):
    exp, state, info = village2
    assert exp.n_dg == 15
    assert info["drift"] < 1e-3  # the closed loop's last tenth hardly moved
    assert info["held_vs_loop"] < 1e-3  # and the held plant is where the loop ended
    assert abs(state.omega - exp.gains.omega_ref) < 1e-2
    v_dg1 = state.v_bus[exp.system.dg_bus[0] - 1]
    assert 390.0 < v_dg1 < 401.0


@pytest.mark.slow
def test_shipped_feeder_matches_runpp(village2):
    exp, state, _ = village2
    net, sources = _net_and_sources(FEEDER)
    c = pp_check.compare(net, sources, exp.system, state, slack=1)
    assert c.ok, (np.abs(c.dv_pct).max(), c.dp_pct, c.dq_pct)
    assert c.extra_buses == 0
    # another slack gives the same verdict
    assert pp_check.compare(net, sources, exp.system, state, slack=exp.n_dg).ok


@pytest.mark.slow
def test_mismatched_models_are_caught(village2):
    exp, state, _ = village2
    net, sources = _net_and_sources(FEEDER)
    no_shunt = pp_check.compare(net, sources, exp.system, state, shunt=False)
    assert not no_shunt.ok
    wrong = copy.deepcopy(net)
    wrong.load.loc[wrong.load.index[:6], "p_mw"] *= 1.05  # six loads 5 % heavier
    c = pp_check.compare(wrong, sources, exp.system, state)
    assert not c.ok and abs(c.dp_pct) > pp_check.PQ_TOL_PCT


@pytest.mark.slow
def test_cigre_feeder_passes_the_check_and_a_wrong_file_fails(tmp_path, capsys):
    out = tmp_path / "cigre.toml"
    argv = ["system", "import", "cigre_network_lv", "--dg-type", "mixed", "-o", str(out)]
    for bus in CIGRE_DGS:
        argv += ["--dg-bus", bus]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(["system", "check", str(out), "--duration", "2"]) == 0
    text = capsys.readouterr().out
    assert "PASS" in text and "Bus R18" in text
    spec = decode_system(out.read_bytes())
    first = next(ld for ld in spec.load if ld.p)
    wrong = out.read_text().replace(f"p = {first.p!r}", f"p = {first.p * 1.2!r}", 1)
    bad = tmp_path / "cigre_wrong.toml"
    bad.write_text(wrong)
    assert main(["system", "check", str(bad), "--duration", "2"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_check_of_a_file_that_was_not_imported_is_one_line_exit_2(capsys):
    assert main(["system", "check", str(ROOT / "scenarios" / "systems" / "bidram4.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no [source] table" in err and len(err.splitlines()) == 1


def test_pinning_study_on_the_feeder_resolves_every_run():
    from gridswarm.sweep.study import load_study

    study = load_study(ROOT / "studies" / "village2_pins.toml")
    assert len(study.runs) == 10
    assert study.experiment.n_dg == 15
