"""What a swarm run leaves and says at its end: ``report.json`` and the recorder's rejects.

:func:`write_report` builds the report with the same function ``gridswarm report RUN.mcap`` uses,
on the recording (:func:`gridswarm.recording.report_cmd.report_from_mcap`), adds the recording's
segments, writes it atomically and says the recorder's rejected messages once per kind
(:class:`Rejects`, which the launcher also feeds while the run goes on). When the recording cannot
be read back after a failed or interrupted run, the report is the message counts of the
processes' Stats alone, marked ``partial``.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from bus import messages as msg
from gridswarm.exceptions import LaunchError
from gridswarm.experiment import message_counts as counts
from gridswarm.files import write_atomic
from gridswarm.run.failover import join_segments

__all__ = ["Rejects", "preload", "write_report"]

log = logging.getLogger("gridswarm.run.launcher")  # said as the launcher's own lines


_REPORT_MODULES = ("gridswarm.recording.report_cmd", "gridswarm.experiment.metrics",
                   "gridswarm.experiment.events", "gridswarm.recording.readback")  # fmt: skip


def preload() -> None:
    """Import what :func:`write_report` imports, in a daemon thread: called while the launcher
    waits for the recorder to finish its files (the report is read from them afterwards)."""
    import importlib
    import threading

    def load() -> None:
        for name in _REPORT_MODULES:
            try:
                importlib.import_module(name)
            except Exception as exc:  # imported again by write_report, which says why
                log.debug("%s not preloaded: %s", name, exc)

    threading.Thread(target=load, name="report-imports", daemon=True).start()


def write_report(
    folder: Path,
    *,
    run_id: str,
    scenario: str,
    wall_s: float,
    partial: bool,
    stats: list[msg.Stats],
    launcher_sent: int,
    n_dg: int,
    rejects: Rejects,
) -> dict:
    """``report.json`` of the run in ``folder``, from its ``run.mcap``; return the report.

    Parameters
    ----------
    folder : Path
        The run folder (``run.mcap``, and ``run.<n>.mcap`` after a recorder failover).
    run_id, scenario : str
        The run's id and its scenario file, as the report names them.
    wall_s : float
        The run's wall time, s (the launcher's measure, until the plant's last tick).
    partial : bool
        The run failed or was interrupted: the report says so, and an unreadable recording
        gives the Stats' message counts instead of an error.
    stats, launcher_sent, n_dg
        Every process's final Stats, the launcher's own messages and the number of DGs: the
        message counts of a partial report without a recording.
    rejects : Rejects
        The recorder's rejects seen during the run, summed up at the end.

    Raises
    ------
    LaunchError
        The recording of a complete run cannot be read back.
    """
    from gridswarm.recording.report_cmd import report_from_mcap

    path = folder / "run.mcap"
    segments = join_segments(folder)
    try:
        report = report_from_mcap(path, scenario=scenario, wall_s=wall_s)
    except (OSError, ValueError) as exc:
        if not partial:
            raise LaunchError(f"{path}: cannot read the recording back: {exc}") from None
        log.warning("no report: %s", exc)
        messages = counts.message_table(stats, launcher_sent=launcher_sent, n_dg=n_dg)
        return {"run": run_id, "messages": messages, "partial": True}
    if partial:
        report["partial"] = True
    if segments:
        report["recording"]["segments"] = segments
    write_atomic(folder / "report.json", json.dumps(report, indent=2) + "\n")
    for line in rejects.summary(_recorder_rejected(path)):
        log.warning("recorder: %s", line)
    return report


class Rejects:
    """The recorder's rejected messages as the terminal shows them: one line per kind.

    A kind is the reason and the message type (``tick out of window``, ``setpoint``); the
    recorder logs the first reject of each key owner (:class:`bus.decoder.Decoder`), with its
    payload, to its log and the MCAP; here the first of each kind is said in one line, and
    :meth:`summary` gives each kind's count at the end.

    >>> r = Rejects()
    >>> text = ("rejected a message on gs/r/agent/dg1/setpoint (agent/dg1): tick out of window; "
    ...         "payload b'{...}' (further rejects on agent/dg1's keys are only counted)")
    >>> r.see(text).split(" (")[0]
    'rejected setpoint messages: tick out of window'
    >>> r.see(text.replace("dg1", "dg2")), r.see("the recorder caught up") is None
    ('', True)
    >>> r.summary({"agent/dg1": 3, "agent/dg2": 4, "plant/main": 1})
    ['rejected 7 setpoint messages: tick out of window (agent/dg1 3, agent/dg2 4)']
    """

    _LINE = re.compile(r"rejected a message on (\S+) \(([^)]*)\): (.+?); payload ")

    def __init__(self) -> None:
        self.owners: dict[tuple[str, str], list[str]] = {}

    def see(self, text: str) -> str | None:
        """None if ``text`` is not a reject; else the line to say now ('' when said before)."""
        m = self._LINE.match(text)
        if m is None:
            return None
        key, owner, reason = m.groups()
        kind = (reason, key.rsplit("/", 1)[-1])
        first = kind not in self.owners
        self.owners.setdefault(kind, []).append(owner)
        if not first:
            return ""
        return (f"rejected {kind[1]} messages: {reason} ({owner}; a count at the end, the "
                "payloads in the recorder's log)")

    def summary(self, counts: dict[str, int]) -> list[str]:
        """One line per kind with its count (the recorder's count of each owner's rejects)."""
        out = []
        for (reason, what), owners in self.owners.items():
            per = {o: counts.get(o, 1) for o in dict.fromkeys(owners)}
            out.append(f"rejected {sum(per.values())} {what} messages: {reason} ("
                       + ", ".join(f"{o} {n}" for o, n in per.items()) + ")")
        return out


def _recorder_rejected(path: Path) -> dict[str, int]:
    """The recorder's count of rejected messages per key owner, from its metadata."""
    from gridswarm.recording.mcap.reader import read_summary

    try:
        found = json.loads(read_summary(path).recorder.get("rejected", "{}"))
    except (OSError, ValueError) as exc:
        log.info("no reject counts: %s", exc)
        return {}
    return {str(k): int(v) for k, v in found.items()} if isinstance(found, dict) else {}
