"""System files: a microgrid written down, ``system = "path/to/feeder.toml"``.

::

    scenarios/systems/bidram4.toml      [[bus]] x4, [[dg]] x4, [[line]] x3, [[load]] x2
          |  (relative to the scenario)
    scenario: system = "systems/bidram4.toml", graph = "bidram4"
          == system = "bidram4" to the last digit (simulate, dq)

Every mistake in the file is one line naming the scenario, the system file and the key.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from gridswarm.exceptions import ScenarioError
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
BIDRAM4 = ROOT / "scenarios" / "systems" / "bidram4.toml"

GOOD = """\
[[dg]]
bus = 1
type = "I"

[[dg]]
bus = 2
type = "II"

[[line]]
from = 1
to = 2
r = 0.23
l = 0.318e-3

[[load]]
bus = 2
p = 10000.0
q = 3000.0
"""


def _scenario(folder: Path, system: str, graph: str = "") -> Path:
    path = folder / "s.toml"
    path.write_text(f'[run]\nsystem = "{system}"\nduration = 0.05\nwarmup = 0.02\n'
                    f'[control]\npins = [1]\n{graph}')
    return path


def test_bidram4_written_out_simulates_as_the_builtin_to_the_last_digit(tmp_path):
    (tmp_path / "systems").mkdir()
    shutil.copy(BIDRAM4, tmp_path / "systems" / "bidram4.toml")
    by_file = load_scenario(_scenario(tmp_path, "systems/bidram4.toml", 'graph = "bidram4"\n'))
    builtin = tmp_path / "b"
    builtin.mkdir()
    by_name = load_scenario(_scenario(builtin, "bidram4"))
    a, b = simulate(by_file).traj, simulate(by_name).traj
    assert a.v_od.shape[1] == 4 and a.t.size > 10
    for name in ("t", "v_od", "omega", "p", "q"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_a_good_file_gives_its_buses_lines_and_loads(tmp_path):
    (tmp_path / "f.toml").write_text(GOOD)
    exp = load_scenario(_scenario(tmp_path, "f.toml", 'graph = { kind = "path" }\n'))
    assert exp.system.dg_bus == (1, 2) and exp.system.n_bus == 2
    assert exp.system.dgs[1].mp == pytest.approx(12.5e-5)
    assert exp.system.loads[0].bus == 2 and exp.n_dg == 2


BAD = [
    ("missing key", GOOD.replace('type = "II"\n', ""), "dg[1].mp: missing (rad/(s W))"),
    ("no such bus", GOOD.replace("to = 2", "to = 9"), "line[0].to: bus 9 does not exist"),
    ("negative r", GOOD.replace("r = 0.23", "r = -0.23"), "line[0].r: Expected `float` >= 0.0"),
    ("unknown key", GOOD.replace("r = 0.23", "r = 0.23\nx = 1"), "line[0]: Object contains "
     "unknown field `x`"),
    ("line missing l", GOOD.replace("l = 0.318e-3\n", ""), "line[0]: Object missing required "
     "field `l`"),
    ("bad type", GOOD.replace('"II"', '"III"'), "dg[1].type"),
    ("load both forms", GOOD.replace("q = 3000.0", "q = 3000.0\nr = 1.0"),
     "load[0]: give either r and l"),
    ("island", GOOD + '[[bus]]\nid = 3\n', "bus 3 is not connected to any DG"),
    ("not toml", "[[dg]\n", "not valid TOML"),
]


@pytest.mark.parametrize(("why", "text", "says"), BAD, ids=[b[0] for b in BAD])
def test_a_bad_system_file_is_one_line_naming_file_and_key(tmp_path, why, text, says):
    (tmp_path / "f.toml").write_text(text)
    scenario = _scenario(tmp_path, "f.toml", 'graph = { kind = "path" }\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(scenario)
    line = str(err.value)
    assert "\n" not in line and says in line, line
    assert line.startswith(f"{scenario}: run.system: {tmp_path / 'f.toml'}: ")


def test_a_device_or_a_missing_file_is_refused_in_one_line(tmp_path):
    with pytest.raises(ScenarioError, match="no such system file"):
        load_scenario(_scenario(tmp_path, "nope.toml", 'graph = "bidram4"\n'))
    (tmp_path / "zero.toml").symlink_to("/dev/zero")
    with pytest.raises(ScenarioError, match=r"zero\.toml: not a regular file"):
        load_scenario(_scenario(tmp_path, "zero.toml", 'graph = "bidram4"\n'))


def test_a_system_file_needs_a_graph(tmp_path):
    (tmp_path / "f.toml").write_text(GOOD)
    with pytest.raises(ScenarioError, match=r"control\.graph: .* has no built-in communication"):
        load_scenario(_scenario(tmp_path, "f.toml"))


def test_the_cli_says_one_line_and_exits_2(tmp_path, capsys):
    from gridswarm.cli import main

    (tmp_path / "f.toml").write_text(GOOD.replace("r = 0.23", "r = -1.0"))
    scenario = _scenario(tmp_path, "f.toml", 'graph = { kind = "path" }\n')
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "line[0].r" in err and "f.toml" in err
