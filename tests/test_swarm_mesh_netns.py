"""Three hosts on one machine: a secured run across meshed routers, in network namespaces.

::

    netns A (hub)                              netns B                      netns C
    gridswarm run --listen tls/A:0             gridswarm router             gridswarm router
      router, plant, recorder, launcher  <---    --connect tls/A   --->       --connect tls/A
    10.231.S.1 ---------- veth, netem 2 ms ---- 10.231.S.2                   |
    10.231.S.5 ------------------------ veth ------------------------------ 10.231.S.6
                                               agents 1, 2, 3               agents 4, 5
                                               (--connect tls/B)            (--connect tls/C)

The 5-bus ring (``scenarios/ring5_pin3.toml``, shortened) with ``security = true``: every link
is mutual TLS, the router-to-router ones too, each router checks its own members with the
run's users and access list. In lockstep the recorded trajectories equal ``gridswarm simulate``
of the same scenario to the last digit, as on one host. The namespaces get a /24 of
10.231.0.0/16 of their own, named by this process's id; every process is ended by its handle
and every namespace (and with it its veth) removed, whatever happens. Skipped only where a
namespace cannot be made (not root, no ``ip``) or ``tc`` is missing; on a kernel built without
``sch_netem`` the link is left undelayed, with a warning.
"""

from __future__ import annotations

import json
import os
import selectors
import shlex
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from bus.router import READY
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.reader import read_summary
from gridswarm.recording.readback import read_trajectory

pytestmark = [pytest.mark.processes, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
AGENTS = {"b": (1, 2, 3), "c": (4, 5)}
"""The DGs whose agents run behind each of the two outer routers."""
DELAY = "2ms"
"""The netem delay on the hub-B link (each way)."""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)


def _must(*args: str) -> None:
    done = _ip(*args)
    assert done.returncode == 0, f"ip {' '.join(args)}: {done.stderr.strip()}"


@dataclass
class Lab:
    """Three namespaces ``a`` (the hub), ``b`` and ``c``, a veth from the hub to each."""

    tag: str
    subnet: int
    made: list[str] = field(default_factory=list)
    procs: list[subprocess.Popen] = field(default_factory=list)

    def ns(self, host: str) -> str:
        return f"{self.tag}{host}"

    def addr(self, host: str) -> str:
        """The address of ``host`` (the hub has two: it answers on the one to B)."""
        return f"10.231.{self.subnet}.{ {'a': 1, 'b': 2, 'c': 6}[host] }"

    def start(self, host: str, argv: list[str], env: dict[str, str] | None = None,
              **popen: object) -> subprocess.Popen:  # fmt: skip
        """``ip netns exec NS argv`` (it execs: the handle's pid is the process's)."""
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *argv], cwd=ROOT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
                                text=True, **popen)  # type: ignore[call-overload]  # fmt: skip
        self.procs.append(proc)
        return proc

    def build(self) -> None:
        for host in "abc":
            _must("netns", "add", self.ns(host))
            self.made.append(self.ns(host))
            _must("-n", self.ns(host), "link", "set", "lo", "up")
        for host, (hub_ip, ip) in {"b": (1, 2), "c": (5, 6)}.items():
            hub_end, far_end = f"{self.tag}a{host}", f"{self.tag}{host}a"
            _must("link", "add", hub_end, "netns", self.ns("a"), "type", "veth", "peer", "name",
                  far_end, "netns", self.ns(host))  # fmt: skip
            for ns, dev, n in ((self.ns("a"), hub_end, hub_ip), (self.ns(host), far_end, ip)):
                _must("-n", ns, "addr", "add", f"10.231.{self.subnet}.{n}/30", "dev", dev)
                _must("-n", ns, "link", "set", dev, "up")
            # the rest of the /24 (the hub's address on B's link, the other host) via the hub
            _must("-n", self.ns(host), "route", "add", f"10.231.{self.subnet}.0/24", "via",
                  f"10.231.{self.subnet}.{hub_ip}")  # fmt: skip
        done = subprocess.run(["ip", "netns", "exec", self.ns("b"), "tc", "qdisc", "add", "dev",
                               f"{self.tag}ba", "root", "netem", "delay", DELAY],
                              capture_output=True, text=True, timeout=30, check=False)  # fmt: skip
        if "kind is unknown" in done.stderr:  # a kernel built without sch_netem: run undelayed
            warnings.warn(f"tc netem: {done.stderr.strip()} (this kernel has no sch_netem): "
                          "the hub-B link is not delayed", stacklevel=1)  # fmt: skip
        else:
            assert done.returncode == 0, f"tc netem: {done.stderr.strip()}"

    def teardown(self) -> None:
        for proc in reversed(self.procs):  # each by its handle: the agents, routers, launcher
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.communicate(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()
        for ns in self.made:  # its veth ends go with it
            _ip("netns", "del", ns)


@pytest.fixture
def lab() -> Iterator[Lab]:
    """Three fresh namespaces, always removed with everything started in them."""
    if shutil.which("ip") is None:
        pytest.skip("no ip command (iproute2): cannot make network namespaces")
    if shutil.which("tc") is None:
        pytest.skip("no tc command (iproute2): cannot delay a link with netem")
    tag = f"gs{os.getpid() % 10**7}"
    probe = _ip("netns", "add", f"{tag}p")
    if probe.returncode != 0:
        pytest.skip(f"cannot make a network namespace here: {probe.stderr.strip()}")
    _ip("netns", "del", f"{tag}p")
    used = _ip("-o", "-4", "addr").stdout
    free = [s for s in range(1, 255) if f"10.231.{s}." not in used]
    assert free, "every /24 of 10.231.0.0/16 is in use here"
    lab = Lab(tag, free[os.getpid() % len(free)])
    try:
        lab.build()
        yield lab
    finally:
        lab.teardown()
    assert not {ns for ns in lab.made} & set(_ip("netns", "list").stdout.split())


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    """``ring5_pin3.toml`` shortened to 0.05 s, secured."""
    text = (ROOT / "scenarios" / "ring5_pin3.toml").read_text()
    assert "duration = 1.5" in text and "[run]\n" in text
    path = tmp_path / "ring5_pin3_mesh.toml"
    path.write_text(text.replace("duration = 1.5", "duration = 0.05")
                    .replace("[run]\n", "[run]\nsecurity = true\n"))  # fmt: skip
    return path


def _invitation(line: str) -> tuple[dict[str, str], list[str]]:
    """The environment file and the command of ``(set -a; . FILE; set +a; exec CMD)``."""
    inner = line.split(": (set -a; ", 1)[1]
    env_path = shlex.split(inner.split(";", 1)[0])[1]
    argv = shlex.split(inner.split("exec ", 1)[1].split(")", 1)[0])
    env = {}
    for entry in Path(env_path).read_text().splitlines():
        name, value = entry.split("=", 1)
        env[name] = shlex.split(value)[0]
    return env, argv


def _lines_until(proc: subprocess.Popen, text: str, timeout: float) -> list[str]:
    """The child's stderr lines up to the first with ``text`` (fail on its end or timeout)."""
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout
    buf = b""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr.fileno(), selectors.EVENT_READ)
        while True:
            lines = buf.decode(errors="replace").split("\n")[:-1]
            if any(text in line for line in lines):
                return lines[: next(i for i, ln in enumerate(lines) if text in ln) + 1]
            left = deadline - time.monotonic()
            assert left > 0 and sel.select(left), f"no {text!r} within {timeout} s: {lines}"
            chunk = os.read(proc.stderr.fileno(), 65536)
            assert chunk, f"the launcher ended before it got going: {lines}"
            buf += chunk


def _python(argv: list[str]) -> list[str]:
    assert argv[0] == "gridswarm", argv
    return [sys.executable, "-m", "gridswarm.cli", *argv[1:]]


def _router(lab: Lab, host: str, line: str) -> str:
    """Start the router of ``host`` from the launcher's line; return where it listens."""
    env, argv = _invitation(line)
    argv[argv.index("--listen") + 1] = f"tls/{lab.addr(host)}:0"
    proc = lab.start(host, _python(argv), env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    ready = proc.stdout.readline()  # the router prints it, or ends (then it is empty)
    assert ready.startswith(READY + " "), f"router {host}: {ready!r} {proc.communicate()[1]}"
    return ready.split()[1]


def test_a_secured_run_across_three_meshed_routers_equals_simulate(
    lab: Lab, scenario: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    dgs = ",".join(str(dg) for group in AGENTS.values() for dg in group)
    launcher = lab.start("a", [sys.executable, "-m", "gridswarm.cli", "run", str(scenario), "--out",
                               str(out), "--json", "--no-progress", "--listen",
                               f"tls/{lab.addr('a')}:0", "--tls-name", lab.addr("b"),
                               "--tls-name", lab.addr("c"), "--external", dgs,
                               "--start-timeout", "120"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    said = _lines_until(launcher, "a router joins the mesh", timeout=120)
    mesh = said[-1]
    invites = {dg: next(ln for ln in said if f"waiting for DG{dg}'s agent" in ln)
               for group in AGENTS.values() for dg in group}  # fmt: skip
    agents = []
    for host, group in AGENTS.items():
        local = _router(lab, host, mesh)
        assert local.startswith(f"tls/{lab.addr(host)}:")
        for dg in group:
            env, argv = _invitation(invites[dg])
            argv[argv.index("--connect") + 1] = local  # through this host's router only
            agents.append(lab.start(host, _python(argv), env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE))  # fmt: skip
    stdout, stderr = launcher.communicate(timeout=300)
    assert launcher.returncode == 0, stderr[-3000:]
    for agent in agents:
        _, err = agent.communicate(timeout=60)
        assert agent.returncode == 0, err[-2000:]
    report = json.loads(stdout.splitlines()[-1])
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(out / "run.mcap")
    for name in ("t", "v_od", "omega", "p", "q"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(reference, name),
                                      err_msg=name)  # fmt: skip
    assert read_summary(out / "run.mcap").message_count == report["messages"]["sent_total"]
    links = report["messages"]["links"]  # consensus crossed B -> hub -> C and back
    assert links["3->4"]["received"] > 0 and links["4->3"]["received"] > 0
    print(f"mesh run: {report['wall_s']:.3f} s wall for {len(reference.t) - 1} ticks")
