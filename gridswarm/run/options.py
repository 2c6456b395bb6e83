"""Options of ``gridswarm run``, checked before anything starts, and the run's configuration.

:class:`RunOptions` holds every flag of ``gridswarm run``; :func:`check_options` refuses a bad
combination with one line naming the flag (``ValueError``, before any process or file exists);
:func:`build_config` resolves a scenario into the document the launcher serves on
``gs/<run>/control/config``: each process's parameters and the run's metadata, built once.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import msgspec

from gridswarm.exceptions import LaunchError, UsageError

if TYPE_CHECKING:  # (parse_seed serves simulate too, which needs neither)
    from gridswarm.experiment.scenario import Experiment

__all__ = ["RunOptions", "build_config", "check_options", "parse_dgs", "parse_seed"]

log = logging.getLogger(__name__)

TimeMode = Literal["lockstep", "realtime"]
"""How simulated time advances (see ``[run] mode``)."""


@dataclass(frozen=True)
class RunOptions:
    """Options of ``gridswarm run`` (each also a command-line flag).

    Attributes
    ----------
    scenario : str or Path
        The scenario TOML file.
    out : str or Path or None
        Output folder (default ``recordings/<run-id>``).
    seed : int or None
        Overrides ``[run] seed`` (the link models' seed).
    mode : {"lockstep", "realtime"} or None
        Overrides ``[run] mode``.
    as_json : bool
        Print the report as one JSON line instead of a table.
    deadline_s : float
        Lockstep: wall seconds the plant waits for a tick's set points, and an agent for a live
        neighbour's message, before going on without (default 1 s).
    restart : bool
        Restart an agent that dies during the run (default False).
    bus_mode : {"peer", "client"} or None
        How the processes join the router (default :data:`bus.session.DEFAULT_MODE`).
    progress : bool or None
        Show a progress bar (default: when stderr is a terminal).
    start_timeout_s : float
        Wall seconds every process gets to become alive (default 60).
    clock_every : int
        The plant publishes a Clock ``tick`` every this many ticks (default 10).
    verbose : int
        Log level of the children (like ``-v``).
    viewer : str or None
        Also stream the run to a Rerun viewer (``"spawn"`` or an address), via the recorder.
    listen : tuple of str
        Where the router listens (default a free loopback port); e.g. ``("tcp/0.0.0.0:7447",)``
        so that agents on other machines can join.
    tls_names : tuple of str
        Extra host names or addresses for the router's TLS certificate (e.g. a NAT address or a
        DNS name that the devices use); only with a ``tls/`` listen endpoint.
    force : bool
        Write over a run already in ``out`` (:func:`gridswarm.run_folders.run_dir`: never over a
        folder holding anything else), and accept a scenario beyond the limits that protect the user
        (:data:`gridswarm.experiment.scenario.MAX_TICKS`,
        :data:`gridswarm.experiment.scenario.MIN_TS`).
    external : tuple of int
        DGs whose agents the launcher does not start: it waits for them to join (on another
        machine, ``gridswarm agent --run RUN --dg I --connect ... --bus-mode client``). Every
        process then joins as a client, since the others' loopback peers are out of reach.
    standby : bool
        Keep a standby recorder ready to take over from one that dies (default True).
    agents_per_process : int or None
        Agents hosted in one OS process (:mod:`gridswarm.run.hosting`; default: by the number
        of agents and cores).
    """

    scenario: str | Path
    out: str | Path | None = None
    seed: int | None = None
    mode: TimeMode | None = None
    as_json: bool = False
    deadline_s: float = 1.0
    restart: bool = False
    bus_mode: str | None = None
    progress: bool | None = None
    start_timeout_s: float = 60.0
    clock_every: int = 10
    verbose: int = 0
    viewer: str | None = None
    listen: tuple[str, ...] = ()
    tls_names: tuple[str, ...] = ()
    external: tuple[int, ...] = ()
    force: bool = False
    standby: bool = True
    agents_per_process: int | None = None


def build_config(exp: Experiment, run_id: str, *, seed: int, mode: TimeMode,
                 deadline_s: float = 1.0, clock_every: int = 10, scenario_name: str = "") -> dict:
    """The document served on ``gs/<run>/control/config``: every process's parameters.

    Keys: ``run``; ``plant`` (:class:`plant.server.PlantRunConfig`); ``agents`` (DG number as
    a string -> :class:`agents.process.AgentRunConfig`, empty with secondary control off);
    ``metadata`` (the run's :class:`gridswarm.experiment.run_metadata.RunMetadata` as its MCAP
    record, which the recorder writes as is); ``scenario`` (name) and ``scenario_text`` (the text
    that was resolved, which the recorder attaches: the file may change on disk while the run goes
    on).
    """
    from agents.process import AgentRunConfig
    from plant.server import PlantRunConfig

    sc = exp.scenario
    ts, n_ticks, n = exp.gains.ts, exp.n_ticks, exp.n_dg
    events, cuts = exp.plant_events(), exp.cut_steps()
    edges = sorted((int(j), int(i)) for j, i in exp.graph.edges)
    secondary = sc.control.secondary
    agents = {}
    if secondary:
        for dg in range(1, n + 1):
            agents[str(dg)] = AgentRunConfig(
                run=run_id, n_dg=n, spec=exp.agent_spec(dg), gains=exp.gains, mode=mode,
                n_ticks=n_ticks, max_age=max(1, round(sc.control.stale_after / ts)),
                deadline_s=deadline_s, seed=seed, edges=edges, links=list(sc.link), cuts=cuts,
            )
    plant = PlantRunConfig(
        run=run_id, system=sc.run.system, resolved=exp.system, plant=sc.plant, load=sc.load,
        initial=sc.run.initial,
        warmup=sc.run.warmup, ts=ts, n_ticks=n_ticks, secondary=secondary,
        agents=[int(k) for k in agents], events=events, mode=mode, deadline_s=deadline_s,
        clock_every=clock_every,
    )
    from gridswarm.recording.mcap.writer import RunMetadata

    meta = RunMetadata.from_experiment(exp, run_id, seed=seed, mode=mode,
                                       scenario=scenario_name)
    return msgspec.to_builtins({
        "run": run_id, "plant": plant, "agents": agents, "metadata": meta.to_record(),
        "scenario": scenario_name, "scenario_text": exp.text,
    })


def parse_seed(text: str) -> int:
    """argparse type of ``--seed``: an integer in 0..2^63-1, as ``[run] seed``."""
    from gridswarm.experiment.scenario import MAX_SEED

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative; seeds are integers in "
                                         f"0..{MAX_SEED}")
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"{value}: seeds are integers in 0..{MAX_SEED}")
    return value


def check_options(cfg: RunOptions, secured: bool) -> RunOptions:
    """``cfg`` checked before anything starts (UsageError naming the flag), with the bus mode
    that security or external agents need."""
    if cfg.mode not in (None, "lockstep", "realtime"):
        raise UsageError(f"--mode {cfg.mode!r}: expected lockstep or realtime")
    if not cfg.deadline_s > 0:
        raise UsageError(f"--deadline {cfg.deadline_s!r}: expected seconds > 0")
    if not 0 < cfg.start_timeout_s < math.inf:
        raise UsageError(f"--start-timeout {cfg.start_timeout_s!r}: expected seconds > 0")
    _check_tls(cfg, secured)
    _warn_if_exposed(cfg.listen, secured)
    if not (secured or cfg.external):
        return cfg
    if cfg.bus_mode == "peer":
        why = ("a secured run ([run] security = true) sends everything through the router, "
               "which checks it" if secured else "with --external agents every process joins "
               "the router")  # fmt: skip
        raise UsageError(f"--bus-mode peer: {why}; use client")
    return dataclasses.replace(cfg, bus_mode="client")


def _check_tls(cfg: RunOptions, secured: bool) -> None:
    over_tls = any(endpoint.startswith("tls/") for endpoint in cfg.listen)
    if over_tls and not secured:
        raise UsageError("--listen tls/...: a run over TLS needs [run] security = true (its "
                         "certificates are made with the run's credentials)")
    if v6 := [ep for ep in cfg.listen if ep.startswith("tls/[")]:
        raise UsageError(f"--listen {v6[0]}: TLS on an IPv6 address does not connect with this "
                         "Zenoh version (measured); listen on tls/0.0.0.0:PORT")
    if cfg.tls_names and not over_tls:
        raise UsageError("--tls-name: only for a router on a tls/ endpoint (--listen tls/...)")
    if bad := [n for n in cfg.tls_names if not re.fullmatch(r"[A-Za-z0-9.:-]{1,253}", n)]:
        raise UsageError(f"--tls-name {bad[0]!r}: expected a host name or an IP address")
    if over_tls and shutil.which("openssl") is None:
        raise LaunchError("--listen tls/...: the openssl command, which makes the run's "
                      "certificates, is not installed")


def _warn_if_exposed(listen: tuple[str, ...], secured: bool) -> None:
    """Warn when the router is reachable beyond this machine without the protection it needs."""
    from bus import security

    loopback = ("127.0.0.1", "::1", "localhost")
    beyond = [ep for ep in listen if security.endpoint_host(ep) not in loopback]
    if beyond and not secured:
        log.warning("the router listens on %s with no security: anyone who reaches it can send "
                    "set points and link commands ([run] security = true and a tls/ endpoint "
                    "protect it)", " ".join(beyond))
    elif secured and [ep for ep in beyond if not ep.startswith("tls/")]:
        log.warning("the router listens on %s without TLS: passwords and data cross the "
                    "network unencrypted (use a tls/ endpoint)", " ".join(beyond))


def parse_dgs(text: str) -> tuple[int, ...]:
    """``--external 3,4`` as DG numbers.

    >>> parse_dgs("3, 4"), parse_dgs("")
    ((3, 4), ())
    """
    try:
        dgs = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise UsageError(f"--external {text!r}: expected DG numbers like 3,4") from None
    if any(dg < 1 for dg in dgs) or len(set(dgs)) != len(dgs):
        raise UsageError(f"--external {text!r}: expected distinct DG numbers >= 1")
    return dgs
