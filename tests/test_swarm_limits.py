"""``gridswarm run`` refuses what would run for days, before anything starts.

::

    duration 1e9 s at ts 1 ms (1e12 ticks) | ts 1 ns | --seed 2^63
        => one line naming the key, exit 2, no folder made (--force lifts the first two)

They were accepted: 2e12 ticks, 47 days of wall time for a run of ts 1 ns, a seed of 10^23.
"""

from __future__ import annotations

import pytest

from gridswarm.cli import main as cli


@pytest.mark.parametrize("text, key", [("ts = 1e-3\nduration = 1e9", "run.duration"),
                                       ("ts = 1e-9\nduration = 1e-3", "run.ts")])
def test_run_refuses_what_would_run_for_days(tmp_path, capsys, text, key) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(f"[run]\n{text}\n[control]\npins = [3]\n")
    assert cli(["run", str(scenario), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and "--force" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit, match="2"):  # argparse's own exit, one line
        cli(["run", str(scenario), "--seed", str(2**63), "--no-progress"])
    assert "seeds are integers in 0..9223372036854775807" in capsys.readouterr().err
