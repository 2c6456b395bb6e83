"""Helpers shared by the recording commands: file names, and a synthetic run for tests and benches.

:func:`synthetic_messages` produces the message stream of a lockstep run without any plant or
agent: per tick the plant's clock and every DG's State, every agent's Consensus and Setpoint,
with voltages and frequencies relaxing exponentially to their references, plus a couple of
events. It is realistic in size and shape (what the recorder, the replayer and the converters
see), so tests and ``bench/record.py`` can exercise them without starting a swarm. For tests
and benches of whole runs: :func:`wait_for_tick` (until a live run's plant reaches a tick) and
:func:`run_pids` (a live run's processes by name, read from ``/proc``).

Examples
--------
>>> msgs = list(synthetic_messages("r1", n_dg=2, n_ticks=3))
>>> len(msgs), msgs[0][0]
(30, 'gs/r1/plant/clock')
>>> sorted({type(m).__name__ for _, m in msgs})
['Clock', 'Consensus', 'Event', 'Setpoint', 'State']
"""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from gridswarm.recording.mcap.writer import McapRecording, RunMetadata

__all__ = [
    "MCAP_NAME",
    "REPORT_NAME",
    "RRD_NAME",
    "RecorderProcess",
    "publish_all",
    "run_pids",
    "synthetic_messages",
    "synthetic_metadata",
    "wait_for_tick",
    "write_synthetic",
]

MCAP_NAME = "run.mcap"
"""File name of a run's MCAP inside its folder."""
RRD_NAME = "run.rrd"
"""File name of a run's Rerun recording inside its folder."""
REPORT_NAME = "report.json"
"""File name of a run's report inside its folder."""


def synthetic_metadata(
    run: str, n_dg: int = 5, ts: float = 1e-3, n_ticks: int = 1000
) -> RunMetadata:
    """Metadata matching :func:`synthetic_messages` (a ring graph, DG1 pinned)."""
    edges = tuple(sorted({(i, i % n_dg + 1) for i in range(1, n_dg + 1)}
                         | {(i % n_dg + 1, i) for i in range(1, n_dg + 1)}))  # fmt: skip
    if n_dg == 1:
        edges = ()
    return RunMetadata(
        run=run, scenario="synthetic", seed=0, mode="lockstep", n_dg=n_dg, pins=(1,),
        edges=edges, mp=tuple(9.4e-5 for _ in range(n_dg)), ts=ts, duration=n_ticks * ts,
    )  # fmt: skip


def synthetic_messages(
    run: str, *, n_dg: int = 5, n_ticks: int = 1000, ts: float = 1e-3
) -> Iterator[tuple[str, bm.Message]]:
    """Yield ``(key, message)`` of a lockstep run of ``n_ticks + 1`` ticks (0..n_ticks).

    Order per tick: clock, the states, the consensus messages, the set points. A ``cut`` event
    on link ``1->2`` at a third of the run and its ``restore`` at two thirds.
    """
    plant = bm.sender("plant", "main")
    cut_at, restore_at = n_ticks // 3, 2 * n_ticks // 3
    for k in range(n_ticks + 1):
        head = bm.header(run, k, ts, plant)
        t = head["t"]
        yield keys.clock(run), bm.Clock(**head, phase="tick")
        decay = math.exp(-t / 0.1)
        for i in range(1, n_dg + 1):
            v = 380.0 - (4.0 + i) * decay
            w = 2 * math.pi * 50 - (0.5 + 0.1 * i) * decay
            yield keys.state(run, i), bm.State(
                **head, dg=i, v_od=v, v_oq=0.01 * i, omega=w,
                p=1000.0 * i + 10 * decay, q=200.0 * i, i_od=10.0 + i, i_oq=0.1,
            )  # fmt: skip
        for i in range(1, n_dg + 1):
            who = bm.header(run, k, ts, bm.sender("agent", keys.agent_id(i)))
            yield keys.consensus(run, i), bm.Consensus(
                **who, dg=i, e_v=-(4.0 + i) * decay,
                e_w=-(0.5 + 0.1 * i) * decay, mp_p=9.4e-5 * 1000.0 * i,
            )  # fmt: skip
            yield keys.setpoint(run, i), bm.Setpoint(
                **who, dg=i, omega_n=314.2 + 0.1 * decay,
                v_n=381.0 + decay,
            )  # fmt: skip
        if k in (cut_at, restore_at) and n_dg >= 2:
            kind = "cut" if k == cut_at else "restore"
            yield keys.event(run, "launcher", "main"), bm.Event(
                **bm.header(run, k, ts, "launcher/main"), kind=kind, link="1->2",
                text=f"link 1->2 {kind}",
            )  # fmt: skip


def write_synthetic(
    path: str | os.PathLike[str],
    run: str = "synthetic",
    *,
    n_dg: int = 5,
    n_ticks: int = 1000,
    ts: float = 1e-3,
    force: bool = False,
    start_ns: int | None = None,
    chunk_size: int = 1 << 20,
) -> Path:
    """Write :func:`synthetic_messages` as an MCAP, message k at ``start_ns + tick * ts``."""
    start = time.time_ns() if start_ns is None else start_ns
    meta = synthetic_metadata(run, n_dg, ts, n_ticks)
    with McapRecording(path, meta, force=force, chunk_size=chunk_size) as rec:
        for key, msg in synthetic_messages(run, n_dg=n_dg, n_ticks=n_ticks, ts=ts):
            at = start + round(msg.tick * ts * 1e9)
            rec.write_message(key, msg, log_time=at, publish_time=at)
    return Path(path)


class RecorderProcess:
    """Run ``gridswarm recorder`` as a child process until stopped (for tests and benches).

    Entering starts it and waits for its liveliness token (its readiness) through ``session``;
    leaving ends it by its handle (SIGTERM, then SIGKILL) if it is still running.

    Parameters
    ----------
    session : zenoh.Session
        A session on the same router, used to watch the token.
    run : str
        Run id.
    connect : str
        Router endpoint.
    out : path-like
        The recorder's ``--out`` folder.
    args : sequence of str
        More command-line arguments (e.g. ``["--no-rrd"]``).
    timeout : float
        Seconds to wait for readiness.
    """

    def __init__(
        self, session: Any, run: str, connect: str, out: str | os.PathLike[str],
        args: Sequence[str] = (), timeout: float = 30.0,
    ) -> None:  # fmt: skip
        self.session, self.run, self.connect = session, run, connect
        self.out = Path(out)
        self.args = list(args)
        self.timeout = timeout
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> RecorderProcess:
        from bus.liveliness import wait_alive

        cmd = [sys.executable, "-m", "gridswarm.cli", "recorder", "--run", self.run,
               "--connect", self.connect, "--out", str(self.out), *self.args]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            wait_alive(self.session, keys.alive_all(self.run, "recorder"),
                       [keys.alive(self.run, "recorder", "main")], self.timeout)  # fmt: skip
        except BaseException:
            self.kill()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()
        self._close_pipes()

    def wait(self, timeout: float = 60.0) -> tuple[int, str, str]:
        """Wait for the child to end; return (exit code, stdout, stderr)."""
        assert self.proc is not None
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out.decode(), err.decode()

    def kill(self) -> None:
        """SIGKILL the child and reap it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def _close_pipes(self) -> None:
        if self.proc is not None:
            for stream in (self.proc.stdout, self.proc.stderr):
                if stream is not None:
                    stream.close()


def publish_all(session: Any, messages: Iterable[tuple[str, bm.Message]]) -> int:
    """Publish ``(key, message)`` pairs in order, one BLOCK publisher per key; return the count."""
    from bus.session import publisher

    n = 0
    with contextlib.ExitStack() as stack:
        pubs: dict[str, Any] = {}
        for key, msg in messages:
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = stack.enter_context(publisher(session, key))
            pub.put(bm.encode(msg))
            n += 1
    return n


def wait_for_tick(locator: str, run: str, tick: int, timeout: float = 120.0) -> None:
    """Block until the plant's Clock of ``run`` reaches ``tick`` (through the router at
    ``locator``); TimeoutError if it does not within ``timeout`` s."""
    import threading

    from bus.session import open_session

    reached = threading.Event()
    dec = Decoder(run)

    def on_clock(sample: Any) -> None:
        c = dec.decode(sample.payload.to_bytes(), bm.Clock, key=str(sample.key_expr))
        if c is not None and c.tick >= tick:
            reached.set()

    with open_session(locator, mode="client") as session:
        sub = session.declare_subscriber(keys.clock(run), on_clock)
        try:
            if not reached.wait(timeout):
                raise TimeoutError(f"run {run} did not reach tick {tick} in {timeout:g} s")
        finally:
            sub.undeclare()


def run_pids(run: str, folder: str | os.PathLike[str] | None = None) -> dict[str, int]:
    """The processes of a live run by name (``plant``, ``recorder``, ``recorder-standby``,
    ``agent-dg<i>``, and ``router`` when ``folder``, the run's folder, is given: it is named
    on the router's command line), from ``/proc``."""
    found: dict[str, int] = {}
    tag = run.encode()
    where = str(folder).encode() if folder is not None else None
    for entry in sorted(Path("/proc").iterdir(), key=lambda e: (len(e.name), e.name)):
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if where is not None and b"bus.router" in cmd and any(where in c for c in cmd):
            found["router"] = int(entry.name)
        if tag not in cmd:
            continue
        if b"agent" in cmd and b"--dg" in cmd:
            found[f"agent-dg{cmd[cmd.index(b'--dg') + 1].decode()}"] = int(entry.name)
        elif b"recorder" in cmd:
            found["recorder-standby" if b"--standby" in cmd else "recorder"] = int(entry.name)
        elif b"plant" in cmd:
            found["plant"] = int(entry.name)
    return found
