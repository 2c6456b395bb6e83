"""The supervisor's replacement of a run's infrastructure: the recorder and the router.

- A recorder that dies is replaced by one recording into the next segment, ``run.<n>.mcap``,
  while the run goes on. The replacement is started ahead of need: a *standby* recorder
  (``gridswarm recorder --standby --segment n``) that has imported what it needs, opened its
  session and fetched the run's config, and waits for SIGUSR1; the supervisor, woken by the
  dead recorder's process handle (:meth:`gridswarm.run.children.Child.watch`, no polling), sends it,
  and starts the next standby. The gap is recorded as a ``lost`` event once the new recorder is
  alive. At the end the segments are joined into ``run.mcap`` (the first kept as
  ``run.0.mcap``) and ``run.rrd`` is rebuilt from it (:func:`join_segments`).
- A router that dies is started again on the same port, where the sessions find it again.

:class:`Failover` is the launcher's part of this; it reaches into the launcher's ``_Swarm`` for
the children, the current tick and the event publisher.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import time
from pathlib import Path
from typing import Any

from bus import keys
from bus import messages as msg
from gridswarm.exceptions import LaunchError
from gridswarm.files import disk_trouble, os_error_line, write_atomic
from gridswarm.run.children import Child, read_line
from gridswarm.run_folders import ROUTER_FILE

__all__ = ["MAX_RESTARTS", "Failover", "join_segments"]

log = logging.getLogger("gridswarm.run.launcher")

MAX_RESTARTS = 5
"""How often the supervisor starts a recorder or the router again before it gives up."""


class Failover:
    """Replace a dead recorder (from a standby) or router; see the module docstring."""

    def __init__(self, swarm: Any, standby: bool = True) -> None:
        self.swarm = swarm
        self.use_standby = standby
        self.gap: tuple[int, int, int | None, float] | None = None  # segment, tick, code, since
        self.router_restarts = 0
        self.standby: Child | None = None

    # ---- the recorder ------------------------------------------------------------------------
    def start_standby(self) -> None:
        """Start the recorder that takes over when the current one dies (idempotent)."""
        sw = self.swarm
        rec = sw.children.get("recorder")
        if not self.use_standby or rec is None or self.standby is not None:
            return
        n = rec.restarts + 1
        child = Child("recorder", self._argv(n, "--standby"), rec.log_path, "recorder",
                      env=rec.env, spawner=rec.spawner)  # fmt: skip
        child.start()
        self.standby = child

    def check(self) -> None:
        """A recorder or router that ended during the run is replaced, and said so."""
        sw = self.swarm
        if sw.router is not None and not sw.router.alive:
            self.restart_router()
        rec = sw.children.get("recorder")
        if rec is not None and not rec.alive and self.gap is None:
            self._replace(rec)
        elif self.gap is not None:
            self.gap_event()

    def _replace(self, rec: Child) -> None:
        sw = self.swarm
        code = rec.returncode
        segment = sw.folder / ("run.mcap" if rec.restarts <= 0 else f"run.{rec.restarts}.mcap")
        if (trouble := disk_trouble(segment)) is not None:  # a replacement would die the same
            raise LaunchError(f"{os_error_line(trouble)}: the recorder exited with code {code} "
                              f"at about tick {sw.tick}; what it wrote is kept ("
                              f"gridswarm recover {segment} makes it readable)")
        if rec.restarts >= MAX_RESTARTS:
            raise LaunchError(f"the recorder exited with code {code} {rec.restarts + 1} "
                              f"times: {rec.last_line() or 'no output'} (log: {rec.log_path})")
        n = rec.restarts + 1
        self.gap = (n, sw.tick, code, time.monotonic())
        standby, self.standby = self.standby, None
        if standby is not None and standby.alive:
            standby.signal(signal.SIGUSR1)  # it is ready: it records from now on
            standby.restarts = n
            standby.watch(sw.on_exit)
            sw.children["recorder"] = standby
            how = "its standby takes over"
        else:
            rec.restarts = n
            rec.argv = self._argv(n)
            rec.start()
            rec.watch(sw.on_exit)
            how = "starting another"
        log.warning("the recorder exited with code %s at about tick %d; recording on into "
                    "run.%d.mcap (%s)", code, sw.tick, n, how)  # fmt: skip
        self.start_standby()

    def _argv(self, segment: int, *extra: str) -> list[str]:
        argv = self.swarm._argv("recorder", "--out", str(self.swarm.folder), "--segment",
                                str(segment), *extra)  # fmt: skip
        if "--mode" not in argv:  # a late peer was seen to get nothing from the peers that
            argv += ["--mode", "client"]  # had met its predecessor: via the router
        return [*argv, "--nice", "0"]  # at a lowered priority it took seconds to start

    def gap_event(self, force: bool = False) -> None:
        """Once the new recorder is alive (or 10 s later): the gap as an event it records."""
        if self.gap is None:
            return
        sw = self.swarm
        n, died, code, since = self.gap
        token = keys.alive(sw.run_id, "recorder", f"segment{n}")
        if not force and token not in sw.alive and time.monotonic() - since < 10.0:
            return
        self.gap = None
        ts = sw.exp.gains.ts
        text = (f"the recorder exited with code {code} at about tick {died}; run.{n}.mcap "
                f"records from about tick {sw.tick} on")
        sw.pub_event.put(msg.encode(msg.Event(
            **msg.header(sw.run_id, sw.tick, ts, str(keys.LAUNCHER)), kind="lost",
            value=(sw.tick - died) * ts, text=text)))
        sw.sent += 1
        log.warning("%s", text)

    def stop_standby(self) -> None:
        """End the standby recorder (it has written nothing)."""
        standby, self.standby = self.standby, None
        if standby is not None:
            standby.stop(5.0)

    # ---- the router --------------------------------------------------------------------------
    def restart_router(self) -> None:
        """Start the dead router again on the same port(s); rewrite ``router.json``."""
        from bus.router import READY

        sw = self.swarm
        router = sw.router
        assert router is not None
        code = router.returncode
        if self.router_restarts >= MAX_RESTARTS:
            raise LaunchError(f"the router exited with code {code} "
                              f"{self.router_restarts + 1} times (log: {router.log_path})")
        self.router_restarts += 1
        log.warning("the router exited with code %s at about tick %d; starting it again on %s",
                    code, sw.tick, " ".join(sw.locators))
        if not sw.cfg.listen:  # it chose a free port: the same one, for the sessions' sake
            router.argv = [*router.argv, *(a for ep in sw.locators for a in ("--listen", ep))]
        router.start(stdout_pipe=True)
        line = read_line(router.proc, 20.0)
        if not line.startswith(READY + " "):
            raise LaunchError(f"the router did not start again: "
                              f"{line.strip() or router.last_line()}")
        router.watch(sw.on_exit)
        write_router_file(sw.folder, sw.run_id, sw.locator, router.pid)


def write_router_file(folder: Path, run: str, locator: str, pid: int | None) -> None:
    """``router.json``: where a live run's router is, for ``gridswarm link``."""
    info = {"run": run, "locator": locator, "pid": pid, "launcher_pid": os.getpid()}
    write_atomic(folder / ROUTER_FILE, json.dumps(info, indent=2) + "\n")


def join_segments(folder: Path) -> list[str]:
    """After a recorder was replaced: its segments joined into ``run.mcap`` (the first one
    kept as ``run.0.mcap``), and ``run.rrd`` rebuilt from it. Returns the segment files."""
    path = folder / "run.mcap"
    later = sorted(folder.glob("run.[0-9]*.mcap"), key=lambda p: int(p.name.split(".")[1]))
    for empty in [p for p in later if p.stat().st_size == 0]:  # a recorder that wrote nothing
        log.warning("%s is empty (its recorder wrote nothing): left out", empty.name)
        later.remove(empty)
    if not later or not path.exists():
        return []
    from gridswarm.recording.recover import join_segments as join
    from gridswarm.recording.rrd.writer import rrd_from_mcap

    first = path.with_name("run.0.mcap")
    os.replace(path, first)
    segments = [first, *later]
    try:
        joined = join(segments, path)
    except BaseException:  # not joined (a full disk): the first segment keeps its name
        os.replace(first, path)
        raise
    log.warning("the recording is in %d segments (%s); joined into %s: %d messages",
                len(segments), ", ".join(p.name for p in segments), path, joined.messages)
    try:
        rrd_from_mcap(path, folder / "run.rrd", force=True)
    except (OSError, ValueError) as exc:
        log.warning("run.rrd not rebuilt from the joined recording: %s", exc)
    return [p.name for p in segments]
