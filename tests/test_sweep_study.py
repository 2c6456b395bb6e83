"""Study files: key paths into the scenario, the expansion into runs, and bad files refused.

    study.toml --(base + [grid] x repeat + [[point]])--> runs --(scenario loader)--> checked
         |
         +-- unknown key path / empty list / wrong type --> one line, exit code 2, nothing run
"""

import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridswarm import cli
from gridswarm.sweep.study import apply_override, load_study

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "ring5_pin3.toml"


def _study(tmp_path: Path, body: str, base: Path = BASE) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(f'base = "{base}"\n{body}')
    return path


def test_grid_times_repeat_plus_points(tmp_path):
    path = _study(tmp_path, """
repeat = 3
[grid]
"control.pins" = [[3], [1, 3]]
"link.*.loss" = [0.0, 0.2]
[[point]]
"control.pins" = [2, 4]
"link.2-3.delay" = 0.002
""")
    study = load_study(path)
    assert len(study.runs) == (2 * 2 + 1) * 3
    assert study.varied == ("control.pins", "link.*.loss", "link.2-3.delay")
    assert len({r.key for r in study.runs}) == len(study.runs)
    assert [r.seed for r in study.runs[:3]] == [0, 1, 2]
    last = tomllib.loads(study.runs[-1].text)
    assert last["control"]["pins"] == [2, 4]
    assert last["link"][-1] == {"from": 2, "to": 3, "delay": 0.002}
    assert study.runs[-1].values == {"control.pins": [2, 4], "link.*.loss": None,
                                     "link.2-3.delay": 0.002}
    one = tomllib.loads(study.runs[3 * 3].text)  # pins [1, 3], loss 0.2, seed 0
    assert one["link"][-1] == {"from": "*", "to": "*", "loss": 0.2}
    assert one["control"]["pins"] == [1, 3] and one["run"]["seed"] == 0


def test_a_point_inside_the_grid_runs_once(tmp_path):
    path = _study(tmp_path, """
[grid]
"control.pins" = [[3], [1, 3]]
[[point]]
"control.pins" = [3]
""")
    assert len(load_study(path).runs) == 2


def test_measurement_path_and_keyed_dg_entries(tmp_path):
    path = _study(tmp_path, """
[grid]
"link.plant-*.delay" = [0.0, 0.001]
"plant.dg.3.mp" = [1.0e-4]
""")
    doc = tomllib.loads(load_study(path).runs[1].text)
    assert doc["link"][-1] == {"from": "plant", "to": "*", "delay": 0.001}
    assert doc["plant"]["dg"] == [{"index": 3, "mp": 1.0e-4}]


@given(st.floats(min_value=0.0, max_value=1.0), st.floats(min_value=0.0, max_value=1.0))
def test_a_later_override_of_the_same_link_wins(first, second):
    doc = {"link": [{"from": 2, "to": 3, "loss": 0.5}]}
    apply_override(doc, "link.*.loss", first)
    apply_override(doc, "link.*.loss", second)
    assert doc["link"] == [{"from": 2, "to": 3, "loss": 0.5},
                           {"from": "*", "to": "*", "loss": second}]


BAD = {
    "unknown key path": ('[grid]\n"run.tss" = [1e-3]\n', 'grid."run.tss"[0]'),
    "unknown section": ('[grid]\n"contrl.pins" = [[3]]\n', "contrl"),
    "empty list": ('[grid]\n"run.ts" = []\n', 'grid."run.ts": an empty list'),
    "wrong type": ('[grid]\n"control.pins" = [3]\n', "control.pins"),
    "out of range": ('[grid]\n"link.*.loss" = [0.2, 1.5]\n', "loss"),
    "not a link": ('[grid]\n"link.2-x.loss" = [0.1]\n', "2-x"),
    "a DG that is not there": ('[grid]\n"control.pins" = [[9]]\n', "DG 9"),
    "into a value": ('[grid]\n"run.ts.x" = [1]\n', "run.ts"),
    "grid not a list": ('[grid]\n"run.ts" = 1e-3\n', 'grid."run.ts": expected a list'),
    "unknown study key": ('repeats = 2\n', "repeats"),
    "bad metric": ('metrics = ["rate_q"]\n', "metrics[0]"),
    "seed twice": ('repeat = 2\n[grid]\n"run.seed" = [1, 2]\n', "repeat"),
    "zero repeats": ('repeat = 0\n', "repeat"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_study_is_one_line_and_exit_2(tmp_path, capsys, case):
    body, names = BAD[case]
    path = _study(tmp_path, body)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gridswarm sweep: error: "), err
    assert names in err, err
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_a_missing_base_is_one_line(tmp_path, capsys):
    path = _study(tmp_path, "", base=tmp_path / "nope.toml")
    assert cli.main(["sweep", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.toml" in err


def test_bad_flags_are_one_line(tmp_path, capsys):
    path = _study(tmp_path, "")
    assert cli.main(["sweep", str(path), "--jobs", "0"]) == 2
    assert cli.main(["sweep", str(path), "--scheduler", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "--jobs" in err[0] and "--scheduler" in err[1]


def test_plot_names_from_key_paths_are_clean(tmp_path):
    """A key path's dots and wildcards are not in the plot's file name."""
    from gridswarm.sweep.plots import plot_study

    rows = [{"link.*.loss": loss, "control.pins": pins, "seed": seed,
             "rate_v": 15.0 * (1 - loss) + seed, "rate_f": 11.8 * (1 - loss)}
            for loss in (0.0, 0.5) for pins in ("[3]", "[1, 3]") for seed in (0, 1)]
    written = plot_study(rows, ("link.*.loss", "control.pins"), ("rate_v",), tmp_path)
    names = sorted(p.name for p in written)
    assert names == ["rate_v_heatmap.png", "rate_v_vs_control_pins.png",
                     "rate_v_vs_link_loss.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == names
