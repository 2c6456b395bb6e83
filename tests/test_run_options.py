"""``gridswarm run``'s options, checked before anything starts.

::

    argv --argparse--> RunOptions --check_options(cfg, secured)--> RunOptions (bus mode settled)
                                    \\--> UsageError naming the flag --cli--> one line, exit 2

Every check runs in this process: a bad option is refused before a router, a child or the run
folder exists, so nothing here starts anything. One case runs ``gridswarm run`` as a child, for
the contract the shell sees (exit code 2, one line on stderr, no traceback, no folder).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from gridswarm.cli import main as cli
from gridswarm.exceptions import UsageError
from gridswarm.run.options import RunOptions, check_options, parse_dgs, parse_seed

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("secured", "options", "says"), [
    (False, {"mode": "fast"}, "--mode 'fast': expected lockstep or realtime"),
    (False, {"deadline_s": 0.0}, "--deadline 0.0: expected seconds > 0"),
    (False, {"start_timeout_s": 0.0}, "--start-timeout 0.0: expected seconds > 0"),
    (False, {"start_timeout_s": float("inf")}, "--start-timeout inf"),
    (False, {"external": (2,), "bus_mode": "peer"}, "--bus-mode peer: with --external"),
    (True, {"bus_mode": "peer"}, "--bus-mode peer: a secured run"),
    (False, {"listen": ("tls/127.0.0.1:0",)}, "needs [run] security = true"),
    (True, {"listen": ("tls/[::]:0",)}, "TLS on an IPv6 address does not connect"),
    (True, {"tls_names": ("gw.example",)}, "--tls-name: only for a router on a tls/ endpoint"),
    (True, {"listen": ("tls/127.0.0.1:0",), "tls_names": ("a b",)}, "expected a host name"),
])  # fmt: skip
def test_a_bad_option_is_refused_naming_its_flag(secured, options, says) -> None:
    with pytest.raises(UsageError) as err:  # a user error: one line, exit 2 at the CLI
        check_options(RunOptions(scenario="s.toml", **options), secured)
    assert says in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("secured", "options", "bus_mode"), [
    (False, {}, None),  # the default (peer) is left to the session
    (False, {"bus_mode": "client"}, "client"),
    (False, {"external": (3,)}, "client"),  # outside agents reach only the router
    (True, {}, "client"),  # a secured run sends everything through the router
    (True, {"listen": ("tls/127.0.0.1:0",), "tls_names": ("gw.example", "10.0.0.7")}, "client"),
])  # fmt: skip
def test_good_options_pass_with_the_bus_mode_they_need(secured, options, bus_mode) -> None:
    cfg = RunOptions(scenario="s.toml", **options)
    checked = check_options(cfg, secured)
    assert checked.bus_mode == bus_mode
    assert checked == RunOptions(scenario="s.toml", **{**options, "bus_mode": bus_mode})


def test_a_router_beyond_loopback_without_protection_is_warned_about(caplog) -> None:
    check_options(RunOptions(scenario="s.toml", listen=("tcp/0.0.0.0:7447",)), False)
    assert "no security" in caplog.text
    caplog.clear()
    check_options(RunOptions(scenario="s.toml", listen=("tcp/0.0.0.0:7447",)), True)
    assert "without TLS" in caplog.text
    caplog.clear()
    loopback = "tcp/127.0.0.1:" + str(7447)  # only checked, never listened on
    check_options(RunOptions(scenario="s.toml", listen=(loopback,)), False)
    assert caplog.text == ""


@pytest.mark.parametrize(("text", "dgs"), [("3,4", (3, 4)), (" 2 , 5 ", (2, 5)), ("", ())])
def test_external_dgs_parse(text, dgs) -> None:
    assert parse_dgs(text) == dgs


@pytest.mark.parametrize(("text", "says"), [
    ("two", "--external 'two': expected DG numbers"),
    ("0", "distinct DG numbers >= 1"),
    ("3,3", "distinct DG numbers >= 1"),
])  # fmt: skip
def test_bad_external_dgs_are_refused(text, says) -> None:
    with pytest.raises(UsageError, match=says):
        parse_dgs(text)


@pytest.mark.parametrize(("text", "says"), [("x", "not an integer"), ("-1", "negative")])
def test_bad_seeds_are_refused(text, says) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=says):
        parse_seed(text)
    assert parse_seed("7") == 7


SCENARIO = '[run]\nsystem = "ring5"\nduration = 0.1\nsecurity = {security}\n[control]\npins = [3]\n'


@pytest.fixture
def scenario(tmp_path: Path):
    """``scenario(secured)``: a short 5-bus scenario file."""

    def write(secured: bool = False) -> Path:
        path = tmp_path / f"ring5_{'secured' if secured else 'open'}.toml"
        path.write_text(SCENARIO.format(security=str(secured).lower()))
        return path

    return write


@pytest.mark.parametrize(("secured", "argv", "says"), [
    (False, ["--external", "9"], "--external 9: no agent of that DG"),
    (False, ["--external", "two"], "--external 'two': expected DG numbers"),
    (False, ["--external", "2", "--start-timeout", "0"], "--start-timeout 0.0"),
    (True, ["--bus-mode", "peer"], "--bus-mode peer"),
    (False, ["--listen", "tls/127.0.0.1:0"], "needs [run] security = true"),
    (False, ["--seed", "-1"], "negative"),
])  # fmt: skip
def test_the_command_line_gives_one_line_and_starts_nothing(scenario, tmp_path, capsys, secured,
                                                            argv, says) -> None:  # fmt: skip
    out = tmp_path / "run"
    try:
        code = cli(["run", str(scenario(secured)), "--out", str(out), "--no-progress", *argv])
    except SystemExit as stop:  # argparse's own errors (a bad --seed)
        code = stop.code
    assert code == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert says in line
    assert not out.exists()


@pytest.mark.processes
def test_exit_code_contract_of_a_bad_flag(scenario, tmp_path) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "run", str(scenario(True)), "--out", str(out),
         "--bus-mode", "peer"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and done.stdout == ""
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("gridswarm run: error: --bus-mode peer")
    assert not out.exists()
