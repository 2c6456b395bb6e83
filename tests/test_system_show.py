"""``gridswarm system show FILE|NAME [--graph G] [--png PATH]``: tables and a drawing.

::

    scenarios/systems/bidram4.toml --> DGs | lines | loads tables (stdout)
    ring:8 --graph small-world,...  --> the same, plus a PNG (buses, lines, DGs, links)

Checked: what the tables say comes from the system (bus of each DG, line impedances, load
powers), the PNG decodes to an image, and bad input is one line with exit code 2.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gridswarm.cli import main

ROOT = Path(__file__).resolve().parent.parent
BIDRAM4 = ROOT / "scenarios" / "systems" / "bidram4.toml"


def test_show_a_system_file_prints_dgs_lines_and_loads(capsys):
    assert main(["system", "show", str(BIDRAM4)]) == 0
    out = capsys.readouterr().out
    assert "4 buses, 4 DGs, 3 lines, 2 loads" in out
    rows = [line for line in out.splitlines() if line.startswith("│")]
    dg_rows = [r.split("│")[1:4] for r in rows[:4]]
    assert [[c.strip() for c in r] for r in dg_rows] == [
        ["1", "1", "I"], ["2", "2", "I"], ["3", "3", "II"], ["4", "4", "II"]]
    assert "1.847" in out and "15.3" in out and "7.6" in out


def test_show_a_family_with_a_generated_graph_draws_a_png(tmp_path, capsys):
    png = tmp_path / "ring8.png"
    assert main(["system", "show", "ring:8", "--graph", "small-world,k=4,p=0.2,seed=1",
                 "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "8 buses, 8 DGs, 8 lines, 4 loads" in out and "small-world(k=4, p=0.2, seed=1)" in out
    import matplotlib.image as mpimg

    image = mpimg.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image[..., :3].std() > 0  # something is drawn
    assert not list(tmp_path.glob("*.part"))


def test_show_a_scenario_uses_its_system_and_graph(capsys, tmp_path):
    png = tmp_path / "s.png"
    assert main(["system", "show", str(ROOT / "scenarios" / "ring20_smallworld.toml"),
                 "--png", str(png)]) == 0
    assert "20 DGs" in capsys.readouterr().out and png.stat().st_size > 1000


@pytest.mark.parametrize(("args", "says"), [
    (["ring:x"], "'ring:x': N must be an integer"),
    (["nope.toml"], "no such"),
    (["ring:6", "--graph", "small-world,k=3,p=0.2"], "k = 3 must be even"),
])
def test_bad_input_is_one_line_exit_2(args, says, capsys):
    assert main(["system", "show", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err
