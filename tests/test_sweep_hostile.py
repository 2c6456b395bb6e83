"""Hostile input to studies and sweeps: one line and exit code 2, nothing recorded lost.

    study.toml --(a 10^6 grid, "..", /dev/zero, a 1000-part key path, no runs, itself as base)
        |                                                  --> one line, exit 2, nothing written
        v
    gridswarm sweep --out DIR  (DIR: a simulate run, another study's sweep --> refused)
        |   --jobs 1000 on 2 cores --> capped at the cores, said in one line
        v
    DIR/results.jsonl --(torn last line)--> --resume appends on a new line, summary = tables
                      --(null, [1,2], 42, {}, a row without its fields)--> refused by line number
    Ctrl-C to the process group --> rows kept, no worker traceback
    a full (ENOSPC) or read-only (EROFS) disk --> one line naming the path; no table that
                                                  reads as complete and is not
"""

import json
import logging
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import tomllib
import uuid
from datetime import timedelta
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gridswarm import cli
from gridswarm.exceptions import GridswarmError, StudyError
from gridswarm.sweep import dask_runner as sweep
from gridswarm.sweep import results, study
from gridswarm.sweep.study import MAX_RUNS, apply_override, load_study

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "ring5_pin3.toml"
SMALL = f"""
base = "{BASE}"
metrics = ["rate_v"]
[grid]
"control.pins" = [[3], [1, 3]]
"run.duration" = [0.05]
"run.warmup" = [0.1]
"""
"""Two quick runs (50 ms each after a 0.1 s warm-up)."""


def _study(tmp_path: Path, body: str, base: Path | str = BASE, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'base = "{base}"\n{body}')
    return path


def _one_line_error(capsys, *names: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gridswarm sweep: error: "), err
    for name in names:
        assert name in err, err
    return err


def _sweep_proc(*args: str, timeout: float = 300, cwd: Path = ROOT,
                mem: int | None = None) -> subprocess.CompletedProcess:  # fmt: skip
    def limit() -> None:
        if mem is not None:
            resource.setrlimit(resource.RLIMIT_AS, (mem, mem))

    return subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "sweep", *args, "--no-progress"],
        capture_output=True, text=True, cwd=cwd, timeout=timeout, check=False, preexec_fn=limit,
    )


def _table_rows(out: Path) -> int:
    return pq.read_table(out / "results.parquet").num_rows


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> Path:
    """A finished sweep of :data:`SMALL` (2 rows): copy it before changing it."""
    tmp = tmp_path_factory.mktemp("swept")
    (tmp / "small.toml").write_text(SMALL)
    proc = _sweep_proc(str(tmp / "small.toml"), "--out", str(tmp / "out"), "--jobs", "1",
                       "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["ran"] == 2
    return tmp / "out"


@pytest.fixture
def copy_of(swept, tmp_path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(swept, out)
    return out


# ------------------------------------------------------------------ refused before anything runs


def test_a_grid_of_a_million_points_is_refused_before_it_is_expanded(tmp_path, monkeypatch):
    values = ", ".join(str(400.0 + i) for i in range(100))
    body = "[grid]\n" + "".join(f'"control.c_{k}" = [{values}]\n' for k in "vwp")
    path = _study(tmp_path, body)

    def expanded(*_args, **_kw):
        raise AssertionError("the grid was expanded before it was counted")

    monkeypatch.setattr(study, "_expand", expanded)
    monkeypatch.setattr(study, "_check_each_value", expanded)
    with pytest.raises(StudyError, match=r"1,000,000 runs \(grid 100 x 100 x 100") as err:
        load_study(path)
    assert f"at most {MAX_RUNS:,}" in str(err.value) and "\n" not in str(err.value)


def test_repeat_counts_towards_the_cap(tmp_path):
    path = _study(tmp_path, 'repeat = 10000\n[grid]\n"control.c_v" = [400.0, 300.0]\n')
    with pytest.raises(StudyError, match="20,000 runs"):
        load_study(path)


def test_a_study_that_runs_nothing_is_refused(tmp_path, capsys):
    path = _study(tmp_path, "repeat = 3\n")
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, "nothing to run", "[grid]", "[[point]]")
    assert not (tmp_path / "out").exists()


def test_a_point_with_only_a_label_runs_the_base(tmp_path):
    path = _study(tmp_path, '[[point]]\nlabel = "as is"\n')
    assert len(load_study(path).runs) == 1


@pytest.mark.parametrize("name", ["..", "."])
def test_a_study_named_dot_dot_is_refused_and_writes_nothing(tmp_path, capsys, monkeypatch,
                                                             name):  # fmt: skip
    work = tmp_path / "work" / "recordings"
    work.mkdir(parents=True)
    (work / "results.csv").write_text("mine\n")
    monkeypatch.chdir(work.parent)
    path = _study(tmp_path, f'name = "{name}"\n[grid]\n"run.ts" = [1e-3]\n')
    assert cli.main(["sweep", str(path)]) == 2
    _one_line_error(capsys, "name", repr(name), "not a folder name")
    assert sorted(p.name for p in work.iterdir()) == ["results.csv"]
    assert (work / "results.csv").read_text() == "mine\n"


def test_a_file_stem_of_dots_is_no_folder_name_either(tmp_path):
    path = _study(tmp_path, '[grid]\n"run.ts" = [1e-3]\n', name="...toml")
    assert Path("...toml").stem == ".."
    assert load_study(path).name not in (".", "..")


def test_a_key_path_of_a_thousand_parts_is_one_line(tmp_path, capsys):
    key = ".".join(["a"] * 1000)
    with pytest.raises(ValueError, match="more than 8 parts"):
        apply_override({}, key, 1)
    path = _study(tmp_path, f'[grid]\n"{key}" = [1]\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = _one_line_error(capsys, "1000 parts", "at most 8")
    assert len(err) < 300, err


def test_values_nested_too_deep_are_one_line(tmp_path, capsys):
    path = _study(tmp_path, f'[grid]\n"run.ts" = [{"[" * 600}1{"]" * 600}]\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, "nested too deep")


def test_an_event_the_base_does_not_have_says_it_has_none(tmp_path, capsys):
    path = _study(tmp_path, '[grid]\n"event.5.t" = [1.0]\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, 'grid."event.5.t"[0]', "the base has 0 [[event]] entries")


def test_a_base_that_is_the_study_itself_says_so(tmp_path, capsys):
    path = tmp_path / "self.toml"
    path.write_text('base = "self.toml"\n[grid]\n"run.ts" = [1e-3]\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, "base: names the study file itself")
    other = _study(tmp_path, '[grid]\n"run.ts" = [1e-3]\n', base=path, name="other.toml")
    assert cli.main(["sweep", str(other), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, "is a study file (it has a base), not a scenario")


@pytest.mark.parametrize("address", ["foo://bar", "tcp://", "tcp://host:99999", "tcp://a b:1"])
def test_a_scheduler_address_that_is_not_one_is_one_line(tmp_path, capsys, address):
    path = _study(tmp_path, '[grid]\n"run.ts" = [1e-3]\n')
    assert cli.main(["sweep", str(path), "--scheduler", address]) == 2
    _one_line_error(capsys, "--scheduler", repr(address))


def test_jobs_beyond_the_cores_are_capped_with_one_line(caplog, monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    with caplog.at_level(logging.WARNING, logger="gridswarm.sweep.dask_runner"):
        assert sweep.n_workers(1000, "simulate", 20) == 2
    assert [r.getMessage() for r in caplog.records] == [
        "--jobs 1000: capped at 2, the cores here (--force starts 1000)"]
    caplog.clear()
    assert sweep.n_workers(1000, "simulate", 20, force=True) == 20  # never more than the runs
    assert sweep.n_workers(None, "simulate", 1) == 1 and sweep.n_workers(None, "swarm", 9) == 1
    assert not caplog.records


# ------------------------------------------------------------------------- not a regular file


def _dev_zero_cases(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    graph = _study(tmp_path, '[grid]\n"control.graph" = ["/dev/zero"]\n', name="graph.toml")
    base = _study(tmp_path, '[grid]\n"run.ts" = [1e-3]\n', base="/dev/zero", name="base.toml")
    return {"study": (Path("/dev/zero"), "/dev/zero: not a regular file"),
            "base": (base, "base: /dev/zero: not a regular file"),
            "control.graph": (graph, "control.graph: /dev/zero: not a regular file")}


@pytest.mark.processes
@pytest.mark.parametrize("case", ["study", "base", "control.graph"])
def test_dev_zero_is_not_read(tmp_path, case):
    path, names = _dev_zero_cases(tmp_path)[case]
    # bounded memory: reading /dev/zero to its end would pass it and end in a MemoryError
    proc = _sweep_proc(str(path), "--out", str(tmp_path / "out"), timeout=120, mem=3 << 30)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and names in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def test_the_loaders_read_only_regular_files(tmp_path):
    from gridswarm.exceptions import ScenarioError
    from gridswarm.experiment.scenario import load_scenario
    from selector.exceptions import GraphError
    from selector.graphs import read_edgelist

    with pytest.raises(GraphError, match="/dev/zero: not a regular file"):
        read_edgelist("/dev/zero")
    with pytest.raises(ScenarioError, match="/dev/zero: not a regular file"):
        load_scenario("/dev/zero")
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenario(tmp_path)


# ------------------------------------------------------------------------------ output folders


def test_sweep_out_a_simulate_run_folder_is_refused(tmp_path, capsys, fast_ring5):
    run = tmp_path / "run"
    assert cli.main(["simulate", str(fast_ring5(tmp_path / "s.toml")), "--out", str(run)]) == 0
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert "report.json" in before
    path = _study(tmp_path, '[grid]\n"run.ts" = [1e-3]\n')
    assert cli.main(["sweep", str(path), "--out", str(run)]) == 2
    _one_line_error(capsys, "holds a run (report.json), not a sweep")
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before


@pytest.mark.processes
def test_resume_with_another_study_is_refused(copy_of, tmp_path, capsys):
    tables = (copy_of / "results.parquet").read_bytes()
    other = tmp_path / "other.toml"
    other.write_text(SMALL.replace("[[3], [1, 3]]", "[[2]]"))
    assert cli.main(["sweep", str(other), "--out", str(copy_of), "--resume"]) == 2
    _one_line_error(capsys, "another study", "2 of its 2 rows")
    assert (copy_of / "results.parquet").read_bytes() == tables
    assert tomllib.loads((copy_of / "study.toml").read_text())["grid"]["control.pins"] == \
        [[3], [1, 3]]  # fmt: skip


@pytest.mark.processes
@pytest.mark.parametrize("line", ["null", "[1, 2]", "42", "{}", '"text"', "ROW-WITHOUT-KEY",
                                  "ROW-WITH-A-BOOL-SEED"])
def test_a_journal_line_that_is_not_a_row_is_refused_by_its_number(copy_of, capsys, line):
    journal = copy_of / "results.jsonl"
    first = json.loads(journal.read_text().splitlines()[0])
    if line == "ROW-WITHOUT-KEY":
        line = json.dumps({k: v for k, v in first.items() if k != "key"})
    elif line == "ROW-WITH-A-BOOL-SEED":
        line = json.dumps({**first, "seed": True})
    with journal.open("a") as fh:
        fh.write(line + "\n")
    before = {p: p.read_bytes() for p in copy_of.rglob("*") if p.is_file()}
    study_file = copy_of / "study.toml"
    assert cli.main(["sweep", str(study_file), "--out", str(copy_of), "--resume"]) == 2
    _one_line_error(capsys, "results.jsonl:3: not a row of a sweep")
    assert {p: p.read_bytes() for p in copy_of.rglob("*") if p.is_file()} == before


@pytest.mark.processes
def test_a_torn_last_line_then_resume_appends_on_a_new_line(copy_of):
    journal = copy_of / "results.jsonl"
    lines = journal.read_text().splitlines()
    journal.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])  # killed mid-write
    proc = _sweep_proc(str(copy_of / "study.toml"), "--out", str(copy_of), "--resume", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    after = journal.read_text().splitlines()
    assert len(after) == 3 and after[1] == lines[1][: len(lines[1]) // 2]
    assert json.loads(after[2])["key"] == json.loads(lines[1])["key"]
    assert (summary["skipped"], summary["ran"], summary["failed"]) == (1, 1, 0)
    assert summary["rows"] == _table_rows(copy_of) == 2


@pytest.mark.processes
@pytest.mark.parametrize("jobs", [["--jobs", "1"], ["--jobs", "2", "--force"]],
                         ids=["in-process", "local-cluster"])
def test_ctrl_c_to_the_process_group_keeps_rows_and_prints_no_traceback(tmp_path, wait_for_line,
                                                                         jobs):
    path = _study(tmp_path, '[grid]\n"run.duration" = [0.4]\n', name="many.toml")
    path.write_text(path.read_text().replace("\n[grid]", "\nrepeat = 16\n[grid]"))
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "gridswarm.cli", "-v", "sweep", str(path), "--out", str(out),
            *jobs, "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
    try:
        wait_for_line(proc, "2/16 runs done", timeout=240)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    text = err.decode(errors="replace")
    assert proc.returncode == 130, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert text.splitlines()[-1] == "gridswarm sweep: interrupted", text
    done = (out / "results.jsonl").read_text().splitlines()
    assert 2 <= len(done) < 16
    assert _table_rows(out) == len(done)


# --------------------------------------------------------------------- a full or read-only disk


@pytest.fixture
def tmpfs(tmp_path):
    """A 256 kB tmpfs mounted at a fresh folder (root only); unmounted after the test."""
    where = tmp_path / f"tmpfs-{uuid.uuid4().hex[:8]}"
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {proc.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _no_part_files_and_tables_whole(out: Path) -> None:
    assert not list(out.rglob("*.part")), list(out.rglob("*.part"))
    for report in out.rglob("report.json"):
        json.loads(report.read_text())
    if (out / "results.parquet").exists():
        assert _table_rows(out) == len(results.read_rows(out / "results.jsonl"))
    for png in out.rglob("*.png"):
        assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 1000


@pytest.mark.processes
def test_a_full_disk_is_one_line_and_leaves_nothing_that_reads_as_complete(tmp_path, tmpfs):
    (tmp_path / "small.toml").write_text(SMALL)
    filler = tmpfs / "filler"
    filler.write_bytes(b"\0" * (256 - 48) * 1024)  # 48 kB left: the runs fit, not the plots
    out = tmpfs / "out"
    proc = _sweep_proc(str(tmp_path / "small.toml"), "--out", str(out), "--jobs", "1", "--plots")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gridswarm sweep: error: {out}"), lines
    assert lines[0].endswith(": no space left on device (ENOSPC)"), lines
    _no_part_files_and_tables_whole(out)
    # room again: --resume finishes it from the journal
    filler.unlink()
    proc = _sweep_proc(str(tmp_path / "small.toml"), "--out", str(out), "--resume", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["rows"] == _table_rows(out) == 2


@pytest.mark.processes
def test_a_read_only_disk_is_one_line_and_the_tables_stay(swept, tmp_path, tmpfs):
    out = tmpfs / "out"
    shutil.copytree(swept, out)
    tables = (out / "results.parquet").read_bytes()
    bigger = tmp_path / "bigger.toml"
    bigger.write_text(SMALL.replace("[[3], [1, 3]]", "[[3], [1, 3], [2]]"))
    subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    proc = _sweep_proc(str(bigger), "--out", str(out), "--resume", timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gridswarm sweep: error: {out}"), lines
    assert lines[0].endswith(": read-only file system (EROFS)"), lines
    assert (out / "results.parquet").read_bytes() == tables


# ------------------------------------------------------------ generated studies (hypothesis)

_PARTS = ["run", "ts", "seed", "duration", "control", "pins", "graph", "select", "m", "c_v",
          "event", "load", "0", "5", "-1", "99999999", "t", "kind", "plant", "dg", "3", "mp",
          "r_n", "link", "*", "2-3", "plant-*", "plant-2", "9-9", "loss", "delay", "label", "",
          "x", "é", " ", "[", "'", '"', "\\"]
_REAL_KEYS = ["run.ts", "run.seed", "run.duration", "control.pins", "control.graph",
              "control.select.m", "control.c_v", "event.0.t", "plant.dg.3.mp", "link.*.loss",
              "link.2-3.delay", "link.plant-*.delay", "load.0.p", "label"]
_key_paths = (st.sampled_from(_REAL_KEYS)
              | st.lists(st.sampled_from(_PARTS), min_size=1, max_size=6).map(".".join)
              | st.text(max_size=30) | st.integers(9, 1200).map(lambda n: ".".join(["a"] * n)))
_scalars = (st.booleans() | st.integers(-2**70, 2**70) | st.floats()
            | st.sampled_from([0.0, 0.3, 1e-3, 1e-7, 2, 400.0, 1e300])
            | st.text(max_size=20) | st.sampled_from(["/dev/zero", "ring5", "", "..", "/"]))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=8)


_GRIDS = st.dictionaries(_key_paths, st.lists(_values, max_size=3) | _values, max_size=3)
_POINTS = st.lists(st.dictionaries(_key_paths, _values, max_size=3), max_size=2)


@st.composite
def _study_docs(draw) -> dict:
    """Half the time a study whose own fields are right and whose grid and points are not
    (what reaches the scenario loader); else any of its fields wrong."""
    if draw(st.booleans()):
        grid = st.dictionaries(_key_paths, st.lists(_values, min_size=1, max_size=3), max_size=3)
        doc: dict = {"base": str(BASE), "grid": draw(grid), "point": draw(_POINTS)}
        if draw(st.booleans()):  # a grid that may well be right
            near = st.sampled_from([1e-3, 5e-4, 0.2, 0.0, 1, 2, [3], [1, 3], "ring5", 0.05])
            doc["grid"] = {draw(st.sampled_from(_REAL_KEYS)): draw(st.lists(near, min_size=1,
                                                                            max_size=3))}
        if draw(st.booleans()):
            doc["repeat"] = draw(st.integers(1, 3))
        if draw(st.booleans()):
            doc["name"] = draw(st.from_regex(r"[A-Za-z0-9_.-]{1,64}", fullmatch=True))
        return doc
    doc = {}
    if draw(st.integers(0, 5)):
        doc["base"] = draw(st.sampled_from([str(BASE), "/dev/zero", "", "nope.toml", "SELF",
                                            "/", str(ROOT / "studies" / "loss.toml")]))
    for key, strategy in [("name", st.text(max_size=70) | st.sampled_from(["..", ".", "a/b"])),
                          ("repeat", st.sampled_from([0, 1, 2, 3, -1, 10_001, 2**63])),
                          ("metrics", st.lists(st.text(max_size=10), max_size=2)),
                          ("axes", st.lists(_key_paths, max_size=2)),
                          ("grid", _GRIDS), ("point", _POINTS), ("extra", _values)]:
        if draw(st.booleans()):
            doc[key] = draw(strategy)
    return doc


def _toml(doc: dict) -> str | None:
    import tomli_w

    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):  # None, NaN keys: not TOML at all; the raw text case covers
        return None


@settings(max_examples=120, deadline=timedelta(seconds=30),
          suppress_health_check=[HealthCheck.too_slow])
@given(_study_docs(), st.binary(max_size=200))
def test_a_generated_study_loads_or_is_refused_in_one_line(doc, raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gen.toml"
        if doc.get("base") == "SELF":
            doc["base"] = str(path)
        text = _toml(doc)
        path.write_bytes(text.encode() if text is not None else raw)
        try:
            loaded = load_study(path)
        except GridswarmError as exc:  # the user's error: one line, naming something
            message = str(exc)
            event(f"refused: {message.rpartition(': ')[2][:30]}")
            assert message and "\n" not in message and "Traceback" not in message, message
            return
        event("loaded")
        assert 1 <= len(loaded.runs) <= MAX_RUNS
        assert loaded.name not in (".", "..") and "/" not in loaded.name


@settings(max_examples=300, deadline=timedelta(seconds=5))
@given(_key_paths, _values)
def test_a_generated_key_path_applies_or_is_one_value_error(key_path, value):
    doc = tomllib.loads(BASE.read_text())
    try:
        apply_override(doc, key_path, value)
    except ValueError as exc:
        assert str(exc) and "\n" not in str(exc)
