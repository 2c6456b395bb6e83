"""``gridswarm simulate``'s ``run.rrd`` written by a child started first (its Rerun import beside
the scenario and the simulation), against the same file written in process.

    gridswarm simulate ring5_pin3 (fresh interpreter) --> parent: no rerun, no pyarrow imported
         |                                                 child:  run.rrd (RrdReader)
         +------ every chunk the same as ------ write_simulation(same experiment) in process
    a rerun that cannot be imported (in the child)  --> the command fails with its error,
                                                        no report.json, no run.rrd, no .part
    a bad scenario with the child started           --> one line, exit 2, the child ended
    opened, then closed without data                --> the child ended, nothing left behind
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import pytest
from rerun.chunk import RrdReader

from gridswarm.cli import main as cli
from gridswarm.recording.rrd import aside as aside_mod

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "ring5_pin3.toml"

_IMPORTS = ("import atexit, sys; from gridswarm import cli; "
            "atexit.register(lambda: print('IMPORTED', *sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('rerun', 'pyarrow')))); "
            "sys.exit(cli.main(sys.argv[1:]))")


def _fresh_simulate(out: Path, *, pythonpath: str = str(ROOT)) -> subprocess.CompletedProcess:
    """``gridswarm simulate`` of the paper's case in a fresh interpreter (within 300 s); its
    stdout ends with the line of what the parent had imported of rerun and pyarrow."""
    env = {**os.environ, "PYTHONPATH": pythonpath}
    return subprocess.run([sys.executable, "-c", _IMPORTS, "simulate", str(SCENARIO), "--out",
                           str(out), "--json", "--seed", "3"], capture_output=True, text=True,
                          timeout=300, env=env, check=False)  # fmt: skip


def _contents(rrd: Path) -> list[tuple]:
    """Every chunk of the file's recording as (entity, static, columns but the row ids),
    sorted: what a viewer shows, whatever the chunk and row ids."""
    out = []
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        cols = tuple((name, repr(batch.column(name).to_pylist()))
                     for name in sorted(batch.schema.names) if "RowId" not in name)  # fmt: skip
        out.append((chunk.entity_path, chunk.is_static, cols))
    return sorted(out)


@pytest.mark.processes  # a fresh interpreter and its child
def test_the_child_writes_what_the_process_itself_would(tmp_path):
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.scenario import load_scenario
    from gridswarm.recording.rrd.writer import write_simulation

    done = _fresh_simulate(tmp_path / "sim")
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "IMPORTED", done.stdout[-300:]  # the child wrote it
    run = __import__("json").loads(done.stdout.splitlines()[-2])["run"]
    assert sorted(p.name for p in (tmp_path / "sim").iterdir()) == ["report.json", "run.rrd"]

    exp = load_scenario(SCENARIO)
    here = write_simulation(exp, simulate(exp, seed=3), tmp_path / "here.rrd", run)
    got, want = _contents(tmp_path / "sim" / "run.rrd"), _contents(here)
    assert len(got) > 20 and got == want


@pytest.mark.processes
def test_a_child_that_cannot_import_rerun_fails_the_command(tmp_path):
    broken = tmp_path / "lib" / "rerun"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('this rerun is broken')\n")
    out = tmp_path / "sim"
    done = _fresh_simulate(out, pythonpath=os.pathsep.join((str(tmp_path / "lib"), str(ROOT))))
    assert done.returncode != 0
    assert "this rerun is broken" in done.stderr, done.stderr
    assert not out.exists() or sorted(p.name for p in out.iterdir()) == []


class _Seen(aside_mod.RrdAside):
    """An :class:`RrdAside` that keeps its process's handle for the test to look at."""

    procs: ClassVar[list[subprocess.Popen]] = []

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        assert self._proc is not None
        self.procs.append(self._proc)


@pytest.mark.processes
def test_a_bad_scenario_ends_the_child(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\nsystem = "ring5"\nts = -1\n')
    monkeypatch.delitem(sys.modules, "rerun", raising=False)  # as in a fresh command
    monkeypatch.setattr(aside_mod, "RrdAside", _Seen)
    _Seen.procs = []
    assert cli(["simulate", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run.ts" in err, err
    assert len(_Seen.procs) == 1 and _Seen.procs[0].poll() is not None  # ended, and reaped
    assert not (tmp_path / "out").exists()


@pytest.mark.processes
def test_opened_then_closed_without_data_leaves_nothing(tmp_path):
    path = tmp_path / "run.rrd"
    with aside_mod.RrdAside() as child:
        proc = child._proc
        child.open("r1", path, edges=[(1, 2), (2, 1)], pins=[1])
    assert proc is not None and proc.poll() is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.processes
def test_the_childs_write_is_the_file_named(tmp_path):
    """A write through the child, in process: the file it answers with, readable, no .part."""
    import numpy as np

    from gridswarm.recording.rrd.series import RrdInput

    data = RrdInput.from_arrays("r2", np.arange(4) * 1e-3, v_od=np.full((4, 2), 380.0),
                                omega=np.full((4, 2), 314.16), p=np.zeros((4, 2)),
                                q=np.zeros((4, 2)), edges=((1, 2), (2, 1)), pins=(1,))  # fmt: skip
    path = tmp_path / "r2.rrd"
    with aside_mod.RrdAside() as child:
        child.open("r2", path, edges=data.edges, pins=data.pins)
        child.send(data)
        assert child.result() == path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r2.rrd"]
    assert RrdReader(path).recordings()[0].recording_id == "r2"
