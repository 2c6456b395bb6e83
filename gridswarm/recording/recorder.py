"""``gridswarm recorder``: the process that writes every message of a run to MCAP (and ``.rrd``).

This module is the process: its parameters (:class:`RecorderConfig`), what it did
(:class:`RecorderResult`), the run's metadata and the launcher's config it records, its command
line. The loop that takes the samples in and writes them is :mod:`gridswarm.recording.receiver`.

It joins the run's router, subscribes to ``gs/<run>/**`` and writes every sample to
``<out>/run.mcap`` at a lowered CPU priority (:data:`NICE`: the plant and the agents are a
tick's critical path; only the writing thread's, so the receive stamps are not late by it), and
only then declares its liveliness token ``gs/<run>/alive/recorder/main``: that token is its
readiness. The log channel of every process of the run is declared at the start, so two runs
of a scenario have the same channels whether a process logged anything or not. What waits for
the writer is bounded (``--capacity`` messages); when that is full the publishers (on
``BLOCK``) wait, and the recorder says at once that it cannot keep up (a warning, and a
``behind`` event in the file).

It stops on ``gs/<run>/control/stop`` or on SIGTERM/SIGINT. After a stop command it keeps
recording until every other process of the run (except the launcher) has gone and their final
Stats are in, or ``linger_s`` passes; then it drains its queue and finishes the MCAP. Unless
told not to, it then writes ``<out>/run.rrd`` from the finished MCAP, in batches
(:func:`gridswarm.recording.rrd.writer.rrd_from_mcap`, as after a failover), so its memory does not
grow with the run (the Rerun SDK's import starts on a thread of its own once the recording is
told to stop: imported while it records, it held the interpreter for up to 90 ms at a time,
and the samples waited to be stamped); with a viewer it also streams to it as it records (a
:class:`gridswarm.recording.rrd.writer.RrdStream` fed every half second with the points received
since, which are then forgotten).

It records every message it gets, hostile ones included (they are evidence), but only messages
that pass the checks every process makes (:class:`bus.decoder.Decoder`: key, owner, run,
ranges, tick) count: stop the recording, feed the ``.rrd`` and the tick gaps; the rest are
counted per owner of their key (metadata ``rejected``). It never drops a message silently: it
counts what it wrote per key kind, the payloads that did not decode as their key's type, the
ticks missing per key (a message lost before it reached the recorder), the largest lag between
a sample's Zenoh timestamp and its arrival and every spell it fell behind; all of it goes into
the file (metadata ``gridswarm.recorder``) and into a warning when something is missing.

Examples
--------
>>> cfg = RecorderConfig(run="r1", connect=("tcp/127.0.0.1:7447",), out=Path("/tmp/r1"))
>>> cfg.mcap_path.name, cfg.rrd_path.name
('run.mcap', 'run.rrd')
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import resource
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus import keys
from bus.joining import SPAWNED_ENV
from gridswarm.exceptions import RecordingError
from gridswarm.recording.mcap.writer import McapRecording, RunMetadata
from gridswarm.recording.receiver import LAG_WARN_S, RecordLoop

__all__ = [
    "NICE",
    "RecorderConfig",
    "RecorderResult",
    "main",
    "metadata_from_scenario",
    "register",
]

log = logging.getLogger(__name__)

NICE = 10
"""How much ``gridswarm recorder`` lowers its writing thread's CPU priority by default.

The recorder only has to keep up on average (a queue, publishers on ``BLOCK``), while the
plant and the agents are a lockstep tick's critical path: on a machine with fewer cores than
processes they should get the CPU first (measured on 2 cores: see ``bench/bus.py``). Only the
writing thread: with the whole process lowered, the thread that stamps each sample's receive
time waited for the CPU too (``bench/lag.py``).
"""


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of one recorder.

    Attributes
    ----------
    run : str
        Run id; the recorder takes ``gs/<run>/**``.
    connect : tuple of str
        Router endpoint(s).
    out : Path
        Folder for ``run.mcap`` and ``run.rrd``.
    scenario : Path or None
        Scenario file: attached to the MCAP, and the run metadata is read from it.
    meta : mapping
        Metadata fields that override the scenario's (e.g. ``{"seed": 3, "mode": "realtime"}``).
    mode : str
        How to join the router: ``"peer"`` or ``"client"`` (default: the bus's default).
    rrd : bool
        Write ``run.rrd`` from the MCAP when the recording ends (default True).
    viewer : str or None
        Also stream to a Rerun viewer while recording (``"spawn"`` or an address, see
        :class:`gridswarm.recording.rrd.writer.RrdStream`).
    force : bool
        Overwrite existing files.
    flush_s : float
        Longest time between MCAP flushes, s (default 0.25): what a recorder killed without
        warning loses, at most.
    capacity : int
        Messages waiting for the writer before the publishers wait (default 16384; each one a
        copy of its key and payload, so about 8 MB when full).
    linger_s : float
        After a stop command, longest wait for the other processes to finish, s (default 10).
    quiet_s : float
        After they have gone, how long the queue must stay empty before finishing, s.
    config_timeout_s : float
        How long to keep asking the launcher's config queryable, s (0: do not ask).
    segment : int
        0 for the run's recorder (``run.mcap``); n > 0 for one started in its place during the
        run (``run.<n>.mcap``, no ``.rrd``: that is rebuilt from the segments at the end),
        which takes the current tick from the first message it accepts.
    standby : bool
        Get ready (session open, config fetched), then wait until told to record (``go``).
    nice : int
        How much the writing thread lowers its CPU priority once the session and the receiving
        thread are up (0: keep; on Linux a thread's own, so Zenoh's threads and the one that
        stamps each sample keep the normal priority).
    """

    run: str
    connect: tuple[str, ...]
    out: Path
    scenario: Path | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)
    mode: str = ""
    rrd: bool = True
    viewer: str | None = None
    force: bool = False
    flush_s: float = 0.25
    capacity: int = 1 << 14
    linger_s: float = 10.0
    quiet_s: float = 0.2
    config_timeout_s: float = 10.0
    segment: int = 0
    standby: bool = False
    nice: int = 0

    @property
    def mcap_path(self) -> Path:
        """``<out>/run.mcap``, or ``<out>/run.<segment>.mcap``."""
        return Path(self.out) / ("run.mcap" if not self.segment else f"run.{self.segment}.mcap")

    @property
    def rrd_path(self) -> Path:
        """``<out>/run.rrd``."""
        return Path(self.out) / "run.rrd"


@dataclass
class RecorderResult:
    """What a recorder did: counts, lag, gaps and the files written."""

    mcap: Path
    rrd: Path | None = None
    messages: int = 0
    invalid: int = 0
    per_kind: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    max_lag_s: float = 0.0
    stopped_by: str = ""
    wall_s: float = 0.0
    rrd_s: float = 0.0
    max_rss_kb: int = 0
    """Peak resident memory of the recorder process, KiB (``getrusage``)."""
    behind: list[dict[str, float]] = field(default_factory=list)
    """Spells it fell behind: ``t_wall`` (start, s since the epoch), ``s``, ``max_lag_s``."""
    stats_missing: list[str] = field(default_factory=list)
    """Members seen whose final Stats it finished without."""


def metadata_from_scenario(run: str, path: Path | None, meta: Mapping[str, Any]) -> RunMetadata:
    """The run metadata from a scenario file (if any) with ``meta`` overriding fields.

    For a recorder started by hand: under ``gridswarm run`` the launcher hands the metadata over
    (on ``gs/<run>/control/config``) and no file is read.
    """
    base = RunMetadata(run=run)
    if path is not None:
        from gridswarm.experiment.scenario import load_scenario

        base = RunMetadata.from_experiment(load_scenario(path), run, scenario=str(path))
    return base.merged(meta) if meta else base


def main(cfg: RecorderConfig, stop: threading.Event | None = None,
         go: threading.Event | None = None) -> RecorderResult:  # fmt: skip
    """Record one run until stopped; always finish the MCAP. Returns the counts.

    Parameters
    ----------
    cfg : RecorderConfig
        What to record and where.
    stop : threading.Event, optional
        Set it to stop like SIGTERM does (for embedding; the CLI wires signals to it).
    go : threading.Event, optional
        With ``cfg.standby``: set it to start recording (the CLI wires SIGUSR1 to it).
    """
    from bus.session import DEFAULT_MODE, open_session

    startup = {"main": time.time_ns()}
    spawned = os.environ.get(SPAWNED_ENV, "")
    if spawned.isdigit():
        startup["spawned"] = int(spawned)
    keys.check_run(cfg.run)
    stop = stop or threading.Event()
    meta = metadata_from_scenario(cfg.run, cfg.scenario, cfg.meta)
    attachments = []
    if cfg.scenario is not None:
        from gridswarm.files import read_input

        attachments.append((Path(cfg.scenario).name, read_input(cfg.scenario, what="scenario")))
    _check_free(cfg)
    mode = cfg.mode or DEFAULT_MODE
    if cfg.rrd and cfg.viewer:  # streamed from the start; a file alone is written at the end
        from gridswarm.recording.rrd import writer as rrd

        rrd.preload()
    t0 = time.monotonic()
    from bus.buslog import log_to_bus

    with (open_session(list(cfg.connect), mode=mode) as session,  # type: ignore[arg-type]
          contextlib.ExitStack() as stack):  # fmt: skip

        def to_bus() -> None:
            stack.enter_context(log_to_bus(session, cfg.run, "recorder", "main"))

        if not cfg.standby:  # a standby's records would land in the recorder it stands by for
            to_bus()
        startup["session"] = time.time_ns()
        meta, extra = _with_config(session, cfg, meta)
        attachments += extra
        startup["config"] = time.time_ns()
        needed = True
        with McapRecording(
            cfg.mcap_path, meta, attachments=attachments, flush_s=cfg.flush_s, force=cfg.force
        ) as rec:
            startup["opened"] = time.time_ns()
            with _rrd_stream(cfg, rec.metadata) as stream:
                loop = RecordLoop(session, cfg, rec, stop, stream, startup)
                if cfg.rrd and not cfg.viewer:  # the SDK's import is not on the run's start
                    from gridswarm.recording.rrd import writer as rrd

                    loop.on_stop = rrd.preload_in_background  # not while it records
                if cfg.standby:  # all set but the subscriber: wait until told
                    needed = _stand_by(go or threading.Event(), stop)
                    startup["activated"] = time.time_ns()
                    if needed:
                        to_bus()
                if not needed:
                    result = RecorderResult(mcap=cfg.mcap_path, stopped_by="standby, not needed")
                else:
                    result = RecorderResult(mcap=cfg.mcap_path, **loop.run())
                loop.finish_rrd()
        if not needed:  # a standby that was not needed leaves no segment behind
            cfg.mcap_path.unlink(missing_ok=True)
        elif cfg.rrd:
            t_rrd = time.monotonic()
            result.rrd = _rrd_from_recording(cfg)
            result.rrd_s = time.monotonic() - t_rrd
        result.wall_s = time.monotonic() - t0
    result.max_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    _say(result)
    return result


def _check_free(cfg: RecorderConfig) -> None:
    if cfg.mcap_path.exists() and not cfg.force:
        raise RecordingError(f"{cfg.mcap_path}: already exists (use --force to overwrite)")


def _stand_by(go: threading.Event, stop: threading.Event) -> bool:
    """Wait, ready, until told to record (True) or to stop (False)."""
    log.info("standing by: recording once told to (SIGUSR1)")
    while not go.is_set():
        if stop.is_set():
            log.info("standby recorder stopped before it was needed")
            return False
        go.wait(0.5)  # a signal's handler sets it: the wait ends at once
    return True


def register(subparsers: Any) -> None:
    """Add ``gridswarm recorder``."""
    p = subparsers.add_parser(
        "recorder", help="record every message of a run to MCAP (and .rrd)",
        description=__doc__.splitlines()[0],
    )  # fmt: skip
    p.add_argument("--run", required=True, help="run id")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")  # fmt: skip
    p.add_argument("--out", required=True, type=Path, help="folder for run.mcap and run.rrd")
    p.add_argument("--scenario", type=Path, help="scenario file (attached; metadata read from it)")
    p.add_argument("--meta-json", default="{}", metavar="JSON",
                   help='metadata overrides, e.g. \'{"seed": 3, "mode": "realtime"}\'')  # fmt: skip
    p.add_argument("--mode", choices=("peer", "client"), default="", help="how to join the router")
    p.add_argument("--no-rrd", action="store_true", help="do not write run.rrd at the end")
    p.add_argument("--viewer", metavar="ADDR",
                   help="stream live to a Rerun viewer: HOST:PORT, a URL or 'spawn'")  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--config-timeout-s", type=float, default=10.0,
                   help="how long to ask the launcher for its config, s (0: never)")  # fmt: skip
    p.add_argument("--flush-s", type=float, default=RecorderConfig.flush_s,
                   help="longest time between flushes, s (default %(default)s)")
    p.add_argument("--linger-s", type=float, default=10.0,
                   help="after stop, longest wait for the others' final counters, s")  # fmt: skip
    p.add_argument("--capacity", type=_positive_int, default=RecorderConfig.capacity,
                   metavar="N", help="samples queued before publishers wait (default "
                   f"{RecorderConfig.capacity})")  # fmt: skip
    p.add_argument("--segment", type=int, default=0, metavar="N",
                   help="record into run.N.mcap, in place of a recorder that died (no .rrd)")
    p.add_argument("--standby", action="store_true",
                   help="get ready (session, config), then wait for SIGUSR1 to start recording")
    p.add_argument("--nice", type=int, default=NICE, metavar="N",
                   help=f"lower the writing thread's CPU priority by N (default {NICE}; 0: keep)")
    p.set_defaults(func=_run)


# ---------------------------------------------------------------------------------------------


def _with_config(
    session: Any, cfg: RecorderConfig, meta: RunMetadata
) -> tuple[RunMetadata, list[tuple[str, bytes]]]:
    """Merge the launcher's config (``gs/<run>/control/config``) into the metadata.

    Asks until an answer comes or ``config_timeout_s`` passes (the launcher may declare its
    queryable after starting us). Its ``metadata`` section (a :class:`RunMetadata` record, built
    once by the launcher) is the run metadata (``--meta-json`` still wins), its ``scenario_text``
    (the scenario as it was resolved) and the whole document become attachments.
    """
    doc = _fetch_config(session, cfg.run, cfg.config_timeout_s)
    if doc is None:
        return meta, []
    attachments = [("config.json", json.dumps(doc, indent=1).encode())]
    fields = doc.get("metadata")
    if isinstance(fields, dict):
        record = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in fields.items()}
        try:
            meta = RunMetadata.from_record({**record, "run": cfg.run}, keys.config(cfg.run))
        except RecordingError as exc:
            log.warning("%s; metadata from the command line only", exc)
        else:
            meta = meta.merged(dict(cfg.meta)) if cfg.meta else meta
    text = doc.get("scenario_text")
    if isinstance(text, str) and text and cfg.scenario is None:
        name = Path(str(doc.get("scenario") or "scenario")).stem or "scenario"
        attachments.insert(0, (f"{name}.toml", text.encode()))
    return meta, attachments


def _fetch_config(session: Any, run: str, timeout: float) -> dict | None:
    """The launcher's config, or None (logged) if none came in ``timeout`` s or it is unreadable."""
    from bus.session import fetch_json

    key = keys.config(run)
    try:
        doc = fetch_json(session, key, timeout, required=False)
    except ValueError as exc:  # JSON or payload problems only lose metadata
        log.warning("%s: unreadable config (%s)", key, exc)
        return None
    if doc is None and timeout > 0:
        log.warning("no answer on %s within %g s: metadata from the command line only",
                    key, timeout)  # fmt: skip
    return doc


def _rrd_stream(cfg: RecorderConfig, meta: RunMetadata) -> Any:
    """What is streamed while recording: to the viewer, if one was asked for (else nothing).

    ``run.rrd`` is not written here: the Rerun SDK keeps an index entry of every chunk a file
    sink writes until the file closes (for the file's footer), about 1.6 KB a chunk, two chunks
    a second per series when fed every half second, which grew the recorder with the run
    (57 MB over ten minutes at 200 Hz). :func:`_rrd_from_recording` writes it at the end.
    """
    from gridswarm.recording.rrd.writer import RrdStream

    return RrdStream(cfg.run, None, viewer=cfg.viewer, edges=meta.edges, pins=meta.pins,
                     every_s=_RRD_EVERY_S)  # fmt: skip


def _rrd_from_recording(cfg: RecorderConfig) -> Path | None:
    """Write ``run.rrd`` from the finished MCAP, in batches (the failover's rebuild, too)."""
    from gridswarm.recording.rrd.writer import rrd_from_mcap

    try:
        return rrd_from_mcap(cfg.mcap_path, cfg.rrd_path, force=cfg.force)
    except RecordingError as exc:
        log.warning("run.rrd not written: %s", exc)
        return None
    except OSError as exc:  # a full disk: the finished MCAP holds the run, run.rrd can follow
        from gridswarm.files import os_error_line

        log.warning("run.rrd not written: %s (gridswarm replay %s --to-rrd makes it)",
                    os_error_line(exc), cfg.mcap_path)
        return None


_RRD_EVERY_S = 0.5
"""How often the recorder hands its points to a live viewer [s] (bounds its memory)."""


def _say(result: RecorderResult) -> None:
    gaps = sum(result.gaps.values())
    if gaps:
        log.warning(
            "%d messages missing before they reached the recorder (tick gaps on %d keys)",
            gaps, len(result.gaps),
        )  # fmt: skip
    if result.max_lag_s > LAG_WARN_S or result.behind:
        log.warning("recorder fell behind %d times: largest lag %.2f s", len(result.behind),
                    result.max_lag_s)
    if result.invalid:
        log.warning("%d payloads did not decode as their key's type (kept as is)", result.invalid)
    if result.rejected:
        log.warning("%d messages failed the checks (recorded, left out of the .rrd): %s",
                    sum(result.rejected.values()), result.rejected)
    log.info(
        "recorded %d messages in %.2f s (%s) -> %s",
        result.messages, result.wall_s, result.stopped_by or "end", result.mcap,
    )  # fmt: skip


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


_SWITCH_S = 2e-4
"""The interpreter's thread switch interval in the recorder [s] (Python's default is 5 ms):
how long the inbox thread may wait for the main thread to let it read the clock."""


def _run(args: Any) -> int:
    try:
        meta = json.loads(args.meta_json)
    except json.JSONDecodeError as exc:
        raise RecordingError(f"--meta-json: not JSON ({exc.msg})") from None
    if not isinstance(meta, dict):
        raise RecordingError("--meta-json: expected a JSON object")
    cfg = RecorderConfig(
        run=args.run,
        connect=tuple(args.connect),
        out=args.out,
        scenario=args.scenario,
        meta=meta,
        mode=args.mode,
        rrd=not args.no_rrd and not args.segment,
        viewer=args.viewer,
        force=args.force,
        flush_s=args.flush_s,
        linger_s=args.linger_s,
        config_timeout_s=args.config_timeout_s,
        capacity=args.capacity,
        segment=args.segment,
        standby=args.standby,
        nice=args.nice,
    )
    sys.setswitchinterval(_SWITCH_S)
    stop, go = threading.Event(), threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: go.set())
    result = main(cfg, stop, go)
    print(
        json.dumps({
            "mcap": str(result.mcap), "rrd": str(result.rrd) if result.rrd else None,
            "messages": result.messages, "invalid": result.invalid, "gaps": result.gaps,
            "rejected": result.rejected,
            "max_lag_s": result.max_lag_s, "stopped_by": result.stopped_by,
            "behind": result.behind, "stats_missing": result.stats_missing,
            "wall_s": round(result.wall_s, 6), "rrd_s": round(result.rrd_s, 6),
            "max_rss_kb": result.max_rss_kb,
        }),
        flush=True,
    )  # fmt: skip
    return 0
