"""``gridswarm run``: launch a swarm (router, recorder, plant, one agent per DG) and supervise it.

This module is the orchestration only: the options and the configuration document are
:mod:`gridswarm.run.options`, a child process is a :class:`gridswarm.run.children.Child`, a
secured run's credentials and the lines that invite external agents are
:mod:`gridswarm.run.credentials`, and ``report.json`` is written by
:mod:`gridswarm.run.outcome` (the report's metrics are :mod:`gridswarm.experiment.metrics`).
What a run does, in order:

1. validate the scenario (:func:`gridswarm.experiment.scenario.load_scenario`) and the options
   (:func:`gridswarm.run.options.check_options`); nothing starts on a bad one;
2. start the embedded router (``python -m bus.router``) and read its READY line; write
   ``router.json`` (run id and locator) into the run folder, for ``gridswarm link``;
3. start the recorder, the plant and one agent per DG as OS processes
   (``python -m gridswarm.cli <role> --run RUN --connect LOC``), each in its own process group and
   with its output in ``logs/<name>.log``; serve their parameters and the run's metadata
   (:func:`gridswarm.run.options.build_config`, built once) on the queryable
   ``gs/<run>/control/config``;
4. wait until every process's liveliness token is present (no sleeps), then send
   ``control/start``; show a progress bar of simulated time on a terminal;
5. at the end (the plant publishes Clock ``end`` and exits; the agents end after their last
   tick), collect every process's Stats, send ``control/stop`` so the recorder finalises
   ``run.mcap``, wait for every child and stop the router; a plant that exits with code 3 has
   found the run diverged (its Event ``diverged`` is recorded): the agents are stopped at once
   (their Stats still go out), the report carries ``diverged`` and the command exits 3;
6. write ``report.json``: :func:`gridswarm.experiment.metrics.build_report` of the trajectory read
   back from ``run.mcap``, plus ``messages`` (per link: sent, received, delivered, dropped, delayed,
   late; rejected per key owner) from the Stats
   (:func:`gridswarm.experiment.message_counts.message_table`).

Ctrl-C or SIGTERM stops every child by its handle (plant and agents first, so their last
messages are recorded, then the recorder, then the router) and leaves a readable MCAP. A child
that fails to start ends the run with one line naming it and its last log line, and nothing left
running. With ``--restart`` the supervisor restarts an agent that died (seen through its
liveliness token, lease about 2 s); the plant holds that DG's last set point meanwhile and the
new agent rejoins from the plant's current tick.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any, Literal

import msgspec
import zenoh

from bus import keys, security
from bus import messages as msg
from bus.buslog import log_to_bus
from bus.decoder import Decoder
from bus.liveliness import RECORDED_TIMEOUT_S
from bus.session import guarded, open_session, publisher
from bus.signals import sigterm_as_interrupt
from gridswarm.exceptions import LaunchError, UsageError
from gridswarm.experiment.events import diverged_line, exit_code
from gridswarm.run import hosting
from gridswarm.run.calibrate import MissWatch
from gridswarm.run.children import Child, read_line
from gridswarm.run.console import Progress, maybe, print_report
from gridswarm.run.credentials import child_env, invite_external, make_credentials
from gridswarm.run.failover import Failover, write_router_file
from gridswarm.run.forkserver import ForkServer, fork_server
from gridswarm.run.options import RunOptions, build_config, check_options, parse_dgs, parse_seed
from gridswarm.run.outcome import Rejects, write_report
from gridswarm.run.outcome import preload as preload_report
from gridswarm.run_folders import ROUTER_FILE
from plant.exceptions import DivergedError

__all__ = ["main", "register"]

log = logging.getLogger(__name__)


def main(cfg: RunOptions) -> dict:
    """Run a scenario through the swarm; return the report (also written to ``report.json``).

    Raises
    ------
    gridswarm.exceptions.ScenarioError
        The scenario is invalid (nothing is started).
    LaunchError
        A process did not start or the plant died (everything started is stopped).
    KeyboardInterrupt
        On Ctrl-C / SIGTERM, after every child is stopped and the files are finalised.
    """
    with fork_server() as spawner:  # first: it imports the children's modules meanwhile
        return _main(cfg, spawner)


def _main(cfg: RunOptions, spawner: ForkServer | None) -> dict:
    from gridswarm.experiment.scenario import load_scenario
    from gridswarm.run_folders import new_run_id, run_dir

    exp = load_scenario(cfg.scenario, force=cfg.force)
    cfg = check_options(cfg, exp.scenario.run.security)
    seed = exp.scenario.run.seed if cfg.seed is None else cfg.seed
    mode = cfg.mode or exp.scenario.run.mode
    if mode == "realtime":
        _check_realtime(exp, cfg.force, cfg.bus_mode)
    run_id = new_run_id(exp.scenario.run.name or Path(cfg.scenario).stem, seed)
    doc = build_config(exp, run_id, seed=seed, mode=mode, deadline_s=cfg.deadline_s,
                       clock_every=cfg.clock_every, scenario_name=str(cfg.scenario))
    if unknown := sorted(set(cfg.external) - {int(k) for k in doc["agents"]}):
        raise UsageError(f"--external {','.join(map(str, unknown))}: no agent of that DG in "
                         f"this scenario (agents: {sorted(map(int, doc['agents'])) or 'none'})")
    n_agents = len(doc["agents"]) - len(cfg.external)
    cfg = dataclasses.replace(cfg, bus_mode=hosting.bus_mode(cfg.bus_mode, n_agents),
                              agents_per_process=hosting.agents_per_process(
                                  cfg.agents_per_process, n_agents,
                                  secured=exp.scenario.run.security))  # fmt: skip
    folder = run_dir(run_id, cfg.out, force=cfg.force)
    sys.stderr.write(f"gridswarm run: {run_id} in {folder}\n")  # first: what link takes
    sys.stderr.flush()
    swarm = _Swarm(cfg, exp, run_id, folder, doc, spawner)
    with sigterm_as_interrupt():
        report = swarm.run()
    print_report(report, folder, cfg.as_json)
    if report.get("diverged"):
        sys.stderr.write(diverged_line(report["diverged"]) + "\n")
    return report


def register(subparsers) -> None:
    """Add ``gridswarm run``."""
    p = subparsers.add_parser("run", help="run a scenario through the swarm of processes")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", help="output folder (default recordings/<run-id>)")
    p.add_argument("--seed", type=parse_seed, help="seed of the link impairments (overrides [run])")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="time mode (overrides [run])")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--deadline", type=float, default=1.0,
                   help="lockstep: wall seconds to wait for a tick's messages (default 1)")
    p.add_argument("--restart", action="store_true", help="restart agents that die")
    p.add_argument("--agents-per-process", type=int, metavar="K",
                   help="agents hosted in one process, on one session, each with its own token "
                        "and keys (default 1 up to 10 agents, then about two processes per core)")
    p.add_argument("--no-standby", action="store_true",
                   help="no standby recorder: start a replacement only when the recorder dies")
    p.add_argument("--force", action="store_true",
                   help="write over a run already in --out; accept a scenario of more than "
                        "1e8 ticks or a ts below 1 us, and a realtime period this machine "
                        "cannot hold")  # fmt: skip
    p.add_argument("--bus-mode", choices=("peer", "client"),
                   help="how processes join the router (default: peer)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where the router listens, repeatable (default: a free loopback port)")
    p.add_argument("--tls-name", action="append", default=[], metavar="NAME",
                   help="another name or address of this host for the router's TLS "
                        "certificate, repeatable")  # fmt: skip
    p.add_argument("--external", metavar="DGS", default="",
                   help="DGs whose agents join from elsewhere, e.g. 3,4 (not started here)")
    p.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                   help="wall seconds every process (and external agent) gets to join "
                        "(default 60)")  # fmt: skip
    p.add_argument(
        "--viewer", nargs="?", const="spawn", metavar="ADDR",
        help="also stream to a Rerun viewer at ADDR (alone: spawn a local one)",
    )
    p.set_defaults(func=_run)


# --------------------------------------------------------------------------------- internals


def _check_realtime(exp: Any, force: bool, bus_mode: str | None) -> None:
    """Refuse a realtime period this machine cannot hold (:mod:`gridswarm.run.calibrate`)."""
    from gridswarm.run.calibrate import realtime_cost, refusal

    cost = realtime_cost(exp, bus_mode)
    line = refusal(exp, cost)
    if line is None:
        log.info("realtime: %s", cost.describe())
    elif not force:
        raise UsageError(line)
    else:
        log.warning("%s; running it anyway (--force)", line.removesuffix(
            " (--force runs it anyway)"))


def _run(args) -> int:
    cfg = RunOptions(
        scenario=args.scenario, out=args.out, seed=args.seed, mode=args.mode,
        as_json=args.json, deadline_s=args.deadline, restart=args.restart,
        bus_mode=args.bus_mode, progress=False if args.no_progress else None,
        verbose=getattr(args, "verbose", 0), viewer=args.viewer,
        listen=tuple(args.listen), external=parse_dgs(args.external),
        tls_names=tuple(args.tls_name),
        start_timeout_s=args.start_timeout, force=args.force, standby=not args.no_standby,
        agents_per_process=args.agents_per_process,
    )
    code = exit_code(main(cfg))
    if Path(sys.argv[0]).name in ("gridswarm", "cli.py"):  # the command, not a caller in Python
        from gridswarm.run.zygote import exit_now

        sys.stdout.flush()  # a reader gone away raises here, for the command line to say
        exit_now(code)  # every child reaped, every session and file closed: no teardown
    return code


class _Swarm:
    """The processes of one run and the launcher's side of the protocol."""

    def __init__(self, cfg: RunOptions, exp: Any, run_id: str, folder: Path, doc: dict,
                 spawner: ForkServer | None = None) -> None:  # fmt: skip
        self.cfg, self.exp, self.run_id, self.folder = cfg, exp, run_id, folder
        self.spawner = spawner  # children are forked from it (gridswarm.run.forkserver)
        self.doc = doc
        self.config_bytes = msgspec.json.encode(doc)
        self.children: dict[str, Child] = {}
        self.router: Child | None = None
        self.locator = ""
        self.locators: list[str] = []
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.stats: dict[str, msg.Stats] = {}
        self.alive: set[str] = set()
        self.decoder = Decoder(run_id, n_dg=exp.n_dg, ts=exp.gains.ts, now=0,
                                   last=exp.n_ticks)
        self.sent = 0
        self.tick = 0
        self.wall_s = 0.0
        self.ended = False
        self.diverged = False  # the plant left its envelope and ended the run (exit code 3)
        self.n_events = 0  # drops, delays, misses ... seen (with the progress bar only)
        self.rejects = Rejects()
        self.misses = MissWatch(len(doc["agents"]), exp.gains.ts)  # realtime: said at once
        self.failover = Failover(self, standby=cfg.standby)
        self.lost: list[str] = []  # children that ended without a clean stop, not brought back
        self.interrupted: KeyboardInterrupt | None = None  # the Ctrl-C or signal that stopped it
        self.started = False
        self.t_start: float | None = None
        self.failure: LaunchError | None = None
        self.creds: dict[str, security.Credentials] | None = None
        self.secrets: Path | None = None  # the router's user list and ACL, operator.env
        self.router_tls: security.TlsFiles | None = None

    # ---- the run ----------------------------------------------------------------------------
    def run(self) -> dict:
        try:
            self._secure()
            self._start_router()
            with (self._session() as session,
                  log_to_bus(session, self.run_id, "launcher", "main")):  # fmt: skip
                self._serve_and_run(session)
        except KeyboardInterrupt as stop:  # before the session, or a second one while stopping
            self.interrupted = stop
        finally:
            self._stop_everything()
            (self.folder / ROUTER_FILE).unlink(missing_ok=True)  # the router is gone
            if self.secrets is not None:  # the credentials die with the run
                shutil.rmtree(self.secrets, ignore_errors=True)
        if not self.started or (self.failure is not None and not self._mcap_ready()):
            if self.failure is not None:
                raise self.failure
            raise self.interrupted or KeyboardInterrupt()  # before the start: nothing to report
        report = self._report(self.interrupted is not None or self.failure is not None)
        if self.interrupted is not None:
            raise self.interrupted
        if self.failure is not None:
            raise self.failure
        return report

    def _serve_and_run(self, session: zenoh.Session) -> None:
        run = self.run_id
        with (
            session.declare_queryable(keys.config(run), guarded(self._on_config_query, log)),
            session.declare_subscriber(keys.stats_all(run), guarded(self._on_stats, log)),
            session.declare_subscriber(keys.clock(run), guarded(self._on_clock, log)),
            session.declare_subscriber(keys.log_all(run, "recorder"),
                                       guarded(self._on_recorder_log, log)),
            maybe(self._progress_shown(), lambda: session.declare_subscriber(
                keys.event_all(run), guarded(self._on_event, log))),
            maybe(self.doc["plant"]["mode"] == "realtime", lambda: session.declare_subscriber(
                keys.event(run, "plant", "main"), guarded(self._on_plant_event, log))),
            session.liveliness().declare_subscriber(
                keys.alive_all(run), guarded(self._on_alive, log), history=True),
            publisher(session, keys.start(run)) as self.pub_start,
            publisher(session, keys.stop(run)) as self.pub_stop,
            publisher(session, keys.event(run, "launcher", "main")) as self.pub_event,
        ):
            try:
                self._spawn_all()  # the config is served by now: no child waits for it
                self._wait_ready()
                self.t_start = time.perf_counter()
                self._control(self.pub_start, "start", "all processes alive")
                self.started = True
                self.failover.start_standby()
                log.info("run %s started: every process is alive", run)
                try:
                    self._supervise()
                finally:
                    if not self._plant_done():
                        self.wall_s = time.perf_counter() - self.t_start
                if self.diverged:  # the agents wait for a tick that will not come
                    self._shutdown("diverged")
                else:
                    self._finish()
                if self.lost:  # the run went on without them: reported, but not a clean run
                    self.failure = LaunchError("; ".join(self.lost) + " (--restart brings an "
                                               "agent back)")
            except KeyboardInterrupt as stop:
                self.interrupted = stop
                log.warning("%s: stopping every process", stop or "interrupted")
                self._shutdown("interrupted")
            except LaunchError as exc:
                self.failure = exc
                self._shutdown(str(exc))

    # ---- processes --------------------------------------------------------------------------
    def _argv(self, role: str, *extra: str) -> list[str]:
        argv = [sys.executable, "-m", "gridswarm.cli"]
        argv += ["-v"] * min(self.cfg.verbose, 2)
        argv += [role, "--run", self.run_id, "--connect", self.locator, *extra]
        if role in ("plant", "agent") and self.cfg.bus_mode:
            argv += ["--bus-mode", self.cfg.bus_mode]
        elif role == "recorder" and self.cfg.bus_mode:
            argv += ["--mode", self.cfg.bus_mode]
        return argv

    def _secure(self) -> None:
        """A secured run: credentials per process, the router's files in a private folder."""
        if self.exp.scenario.run.security:
            self.creds, self.secrets, self.router_tls = make_credentials(
                self.run_id, self.exp.n_dg, self.cfg.listen, self.cfg.tls_names)

    def _env(self, member: str | None) -> dict[str, str]:
        return child_env(self.creds, member)

    def _start_router(self) -> None:
        from bus.router import READY

        argv = [sys.executable, "-m", "bus.router", "--run-file", str(self.folder / ROUTER_FILE)]
        for endpoint in self.cfg.listen:
            argv += ["--listen", endpoint]
        if self.secrets is not None:
            argv += ["--users", str(self.secrets / "users.txt"),
                     "--acl", str(self.secrets / "acl.json")]  # fmt: skip
        if self.router_tls is not None:
            tls = self.router_tls
            argv += ["--tls", str(tls.ca), str(tls.cert), str(tls.key)]
        if self.doc["plant"]["mode"] == "realtime":  # its threads as the loops': SCHED_FIFO
            argv.append("--realtime")
        router = Child("router", argv, self.folder / "logs" / "router.log", "router",
                        env=self._env(None), spawner=self.spawner)  # fmt: skip
        self.router = router
        router.start(stdout_pipe=True)
        line = read_line(router.proc, 20.0)
        if not line.startswith(READY + " "):
            raise LaunchError(f"the router did not start: {line.strip() or router.last_line()}")
        router.watch(self.on_exit)
        self.locators = line.split()[1:]
        self.locator = self.locators[0]
        write_router_file(self.folder, self.run_id, self.locator, router.pid)
        log.info("router at %s", self.locator)

    def _spawn_all(self) -> None:
        """Start the recorder, the agents and the plant (none with Python between its fork and
        exec: a Zenoh session is open here, and so are its threads)."""
        logs = self.folder / "logs"
        rec_args = ["--out", str(self.folder)]  # it takes the metadata from the config
        if self.cfg.viewer:
            rec_args += ["--viewer", self.cfg.viewer]
        specs: list[tuple[str, str, tuple[int, ...] | None, list[str]]] = [
            ("recorder", "recorder", None, rec_args)]
        ours = [n for n in sorted(map(int, self.doc["agents"])) if n not in self.cfg.external]
        per = self.cfg.agents_per_process or 1
        for group in hosting.host_groups(ours, per):
            name = hosting.child_name(group)
            specs.append((name, "agent", group, ["--dg", hosting.dg_list(group)]))
        if per > 1:
            log.info("%d agents, %d per process: %d agent processes", len(ours), per,
                     len(specs) - 1)
        specs.append(("plant", "plant", None, []))  # last: its imports are the longest
        for name, role, dgs, extra in specs:
            dg = dgs[0] if dgs and len(dgs) == 1 else None
            member = keys.Member.agent(dgs[0]) if dgs else keys.Member(role, "main")
            child = Child(name, self._argv(role, *extra), logs / f"{name}.log", role, dg,
                          env=self._env(str(member)), dgs=dgs or (),
                          spawner=self.spawner)  # fmt: skip
            self.children[name] = child
            child.start()
            child.watch(self.on_exit)

    def _expected_tokens(self) -> dict[str, str]:
        tokens = {f"agent-dg{dg} (external)": keys.alive(self.run_id, "agent", keys.agent_id(dg))
                  for dg in self.cfg.external}  # fmt: skip
        for name, child in self.children.items():
            if child.role == "agent":  # named by DG, whatever process hosts it
                tokens |= {f"agent-dg{dg}": keys.alive(self.run_id, "agent", keys.agent_id(dg))
                           for dg in child.dgs}  # fmt: skip
            elif child.role == "plant":
                tokens[name] = keys.alive(self.run_id, "plant", "main")
        return tokens

    def _wait_ready(self) -> None:
        """Wait until every child's token is present; a child that exits first is an error."""
        want = self._expected_tokens()
        invite_external(self.run_id, self.cfg.external, self.locators, self.creds, self.secrets)
        deadline = time.monotonic() + self.cfg.start_timeout_s
        while True:
            recorder_ok = any(k.startswith(keys.alive_all(self.run_id, "recorder")[:-1])
                              for k in self.alive)
            if recorder_ok and all(tok in self.alive for tok in want.values()):
                return
            for child in self.children.values():
                if not child.alive:
                    raise LaunchError(
                        f"{child.name} exited with code {child.returncode} during start-up: "
                        f"{child.last_line() or 'no output'} (log: {child.log_path})"
                    )
            if time.monotonic() > deadline:
                missing = [n for n, tok in want.items() if tok not in self.alive]
                if not recorder_ok:
                    missing.insert(0, "recorder")
                raise LaunchError(f"not alive after {self.cfg.start_timeout_s:g} s: "
                                  f"{', '.join(missing)}")
            self._next_event(0.2)

    def _supervise(self) -> None:
        """Until the plant has ended: progress, restarts, failures."""
        plant = self.children["plant"]
        per_tick = self.exp.n_dg + 2 * len(self.doc["agents"])  # states, set points, consensus
        with Progress(self.cfg, self.exp.n_ticks, self.exp.gains.ts, per_tick,
                      run=self.run_id) as bar:
            while plant.alive and not self._plant_done():
                self._next_event(0.25)
                bar.update(self.tick, self.n_events)
                self._check_agents()
                self.failover.check()
            plant.wait(30.0)
            log.debug("the plant has ended (code %s)", plant.returncode)
            self._plant_stats(plant)
            bar.update(self.exp.n_ticks if self._plant_done() else self.tick, self.n_events)
        code = plant.returncode
        if code == DivergedError.exit_code:  # its Event diverged is in the recording
            self.diverged = True
            return
        if not self._plant_done() and code == 0 and self.failover.router_restarts:
            log.warning("the plant ended cleanly (exit 0), but its final counters did not reach "
                        "the launcher while the router was down; the report is the recording's")
            return
        if not self._plant_done() or code not in (0, None):
            raise LaunchError(f"the plant exited with code {code} before the end: "
                              f"{plant.last_line() or 'no output'} (log: {plant.log_path})")

    def _plant_stats(self, plant: Child, wait_s: float = 5.0) -> None:
        """A plant that ended cleanly sent its final counters first (the recorder confirmed
        them): those still queued here, or still on their way (a forked plant ends within
        milliseconds of sending them), are taken in, for up to ``wait_s`` s."""
        self._drain()
        deadline = time.monotonic() + wait_s
        while (not self._plant_done() and plant.returncode == 0
               and time.monotonic() < deadline):  # fmt: skip
            self._next_event(0.05)

    def _progress_shown(self) -> bool:
        return Progress(self.cfg, 0, 0.0).show

    def _plant_done(self) -> bool:
        """The plant sent its final counters after its last tick (it also sends them when it
        fails, from an earlier tick)."""
        st = self.stats.get("plant/main")
        return st is not None and st.tick >= self.exp.n_ticks

    def _check_agents(self) -> None:
        for child in self.children.values():
            if child.role != "agent" or child.alive or child.proc is None:
                continue
            code = child.proc.returncode
            if code == 0:
                continue  # ended by itself (last tick, tripped); a failing one exits non-zero
            name = hosting.who(child.name, child.dgs)  # a host process: with its DGs
            if self.cfg.restart and child.restarts < 5:
                log.warning("%s died (code %s); restarting it", name, code)
                child.restarts += 1
                child.argv = self._argv("agent", "--dg", hosting.dg_list(child.dgs), "--rejoin")
                child.start()  # it dies with the launcher, as the one it replaces
            elif child.restarts >= 0:
                log.warning("%s died (code %s); the plant holds its last set point",
                            name, code)
                child.restarts = -1  # reported once
                self.lost.append(f"{name} exited with code {code} at about tick "
                                 f"{self.tick} ({child.last_line() or 'no output'}; log: "
                                 f"{child.log_path})")

    def _finish(self) -> None:
        """After the plant's end: wait for the agents' Stats, then stop the recorder."""
        self.failover.gap_event(force=True)
        deadline = time.monotonic() + max(10.0, 3 * self.cfg.deadline_s)
        agents = [c for c in self.children.values() if c.role == "agent"]
        external = {dg: keys.alive(self.run_id, "agent", keys.agent_id(dg))
                    for dg in self.cfg.external}  # fmt: skip
        grace = time.monotonic() + 2.0  # an agent that ended cleanly: its counters in flight
        while time.monotonic() < deadline:
            pending = [str(dg) for c in agents
                       if c.alive or (c.returncode == 0 and time.monotonic() < grace)
                       for dg in c.dgs if f"agent/dg{dg}" not in self.stats]  # fmt: skip
            pending += [str(dg) for dg, token in external.items()
                        if token in self.alive and f"agent/dg{dg}" not in self.stats]  # fmt: skip
            if not pending:
                break
            self._next_event(0.2)
        log.info("end: %d final counters in", len(self.stats))
        deadline += RECORDED_TIMEOUT_S  # each waits for the recorder to confirm its Stats
        for child in agents:
            if not child.wait(max(0.0, deadline - time.monotonic())):
                child.stop(2.0)
        log.info("end: every agent has ended")
        preload_report()  # while the recorder writes its files
        self._stop_recorder("end of run")
        log.info("end: the recorder has ended")

    def _shutdown(self, why: str) -> None:
        """Stop plant and agents (their finally blocks publish Stats), then the recorder."""
        workers = [c for c in self.children.values() if c.role in ("plant", "agent")]
        for child in workers:
            child.signal(signal.SIGTERM)
        for child in workers:
            child.stop(5.0)
        self._stop_recorder(why)

    def _stop_recorder(self, why: str) -> None:
        self.failover.stop_standby()
        recorder = self.children.get("recorder")
        self._drain()
        if recorder is not None and not any("/alive/recorder/" in k for k in self.alive):
            recorder.stop(5.0)  # it never joined (or already left): no stop command to wait for
            return
        if self.started:  # the run's wall time goes into the record, so a report of the file
            self.pub_event.put(msg.encode(msg.Event(  # alone gives the same wall_s and rtf
                **self._head(), kind="end", value=self.wall_s,
                text=f"run ended ({why}) after {self.wall_s:.3f} s wall",
            )))
            self.sent += 1
        self._control(self.pub_stop, "stop", why)
        grace = _recorder_grace_s(self.exp.n_ticks, self.exp.n_dg)
        if recorder is not None and not recorder.wait(grace):
            recorder.stop(10.0)

    def _stop_everything(self) -> None:
        """Every child by its handle: workers, recorder, router; always reaped."""
        self.failover.stop_standby()
        order = [c for c in self.children.values() if c.role in ("plant", "agent")]
        order += [c for c in self.children.values() if c.role == "recorder"]
        for child in order:
            child.signal(signal.SIGTERM)
        for child in order:
            child.stop(10.0)
        if self.router is not None:
            self.router.stop(10.0)

    def _control(self, pub: zenoh.Publisher, action: Literal["start", "stop"], text: str
                 ) -> None:  # fmt: skip
        pub.put(msg.encode(msg.Control(**self._head(), action=action, text=text)))
        self.sent += 1

    def _head(self) -> msg.Header:
        """The header of the launcher's message of the current tick."""
        return msg.header(self.run_id, self.tick, self.exp.gains.ts, str(keys.LAUNCHER))

    # ---- bus --------------------------------------------------------------------------------
    def _session(self):
        mine = self.creds["launcher/main"] if self.creds is not None else None
        return open_session(self.locator, mode="client", credentials=mine)

    def _on_config_query(self, query: zenoh.Query) -> None:
        query.reply(keys.config(self.run_id), self.config_bytes, encoding="application/json")

    def _on_stats(self, sample: zenoh.Sample) -> None:
        st = self.decoder.decode(sample.payload.to_bytes(), msg.Stats, key=str(sample.key_expr))
        if st is not None:
            self.events.put(("stats", st))

    def _on_clock(self, sample: zenoh.Sample) -> None:
        c = self.decoder.decode(sample.payload.to_bytes(), msg.Clock, key=str(sample.key_expr))
        if c is not None:
            self.events.put(("clock", c))

    def on_exit(self, child: Child) -> None:
        """A child ended (called from its watcher thread): the supervisor looks at once."""
        self.events.put(("exited", child.name))

    def _on_recorder_log(self, sample: zenoh.Sample) -> None:
        """The recorder's warnings (it falls behind, it lacks a Stats), said here at once; its
        rejected messages once per kind (:class:`gridswarm.run.outcome.Rejects`), the payloads
        left to its log."""
        rec = self.decoder.decode(sample.payload.to_bytes(), msg.Log, key=str(sample.key_expr))
        if rec is None or rec.level < 3:
            return
        if (line := self.rejects.see(rec.message)) is None:
            log.warning("recorder: %s", rec.message[:300])
        elif line:
            log.warning("recorder: %s", line)

    def _on_event(self, sample: zenoh.Sample) -> None:
        self.events.put(("event", None))

    def _on_plant_event(self, sample: zenoh.Sample) -> None:
        """Realtime: the plant's missed set points, counted per second (:class:`MissWatch`)."""
        ev = self.decoder.decode(sample.payload.to_bytes(), msg.Event, key=str(sample.key_expr))
        if ev is not None and ev.kind == "missed_deadline" and ev.value is not None:
            self.events.put(("missed", (ev.t, ev.value)))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.events.put(("alive", (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)))

    def _next_event(self, timeout: float) -> None:
        try:
            kind, value = self.events.get(timeout=timeout)
        except queue.Empty:
            return
        self._handle(kind, value)
        self._drain()

    def _drain(self) -> None:
        while True:
            try:
                kind, value = self.events.get_nowait()
            except queue.Empty:
                return
            self._handle(kind, value)

    def _handle(self, kind: str, value: Any) -> None:
        if kind == "stats":
            self.stats[f"{value.role}/{value.id}"] = value
            if value.role == "plant" and self.t_start is not None:
                self.wall_s = time.perf_counter() - self.t_start  # the plant's last tick
        elif kind == "clock":
            self.tick = max(self.tick, value.tick)
            if value.phase == "end":
                self.ended = True
        elif kind == "event":
            self.n_events += 1
        elif kind == "missed" and (line := self.misses.add(*value)) is not None:
            log.warning("%s", line)
        elif kind == "alive":
            key, here = value
            (self.alive.add if here else self.alive.discard)(key)

    # ---- results ----------------------------------------------------------------------------
    def _mcap_ready(self) -> bool:
        return (self.folder / "run.mcap").exists()

    def _report(self, partial: bool) -> dict:
        """``report.json`` (:func:`gridswarm.run.outcome.write_report`)."""
        return write_report(
            self.folder, run_id=self.run_id, scenario=str(self.cfg.scenario),
            wall_s=self.wall_s, partial=partial, stats=list(self.stats.values()),
            launcher_sent=self.sent, n_dg=self.exp.n_dg, rejects=self.rejects,
        )


def _recorder_grace_s(n_ticks: int, n_dg: int) -> float:
    """How long the recorder may take to finish after the stop, s: 30 s and its ``run.rrd``.

    The recorder writes ``run.rrd`` from the MCAP once the recording ends, at about 80 000
    messages a second (a state and a set point a tick per DG); a loaded machine is given five
    times that.

    >>> _recorder_grace_s(120_000, 5)
    105.0
    """
    return 30.0 + 5 * n_ticks * 2 * n_dg / 80_000
