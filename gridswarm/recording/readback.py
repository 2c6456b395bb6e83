"""What the report takes from a recording: the trajectory and the final Stats, read back.

The report's figures are computed in memory (:mod:`gridswarm.experiment.metrics`,
:mod:`gridswarm.experiment.message_counts`); this module is where they meet the MCAP file:
:func:`read_trajectory` (the plant's State and the Event messages) and :func:`recorded_stats`
(every process's final Stats), both through the checked reader of
:mod:`gridswarm.recording.mcap.reader`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from bus import messages as bm
from gridswarm.experiment.metrics import Trajectory
from gridswarm.recording.mcap.reader import Damage, Recorded, iter_messages, read_metadata

__all__ = ["read_trajectory", "recorded_stats"]


def read_trajectory(path: str | os.PathLike[str], *, damage: Damage | None = None) -> Trajectory:
    """The :class:`Trajectory` of a recorded run (``run.mcap``), from the file alone.

    Only messages that pass the checks of :func:`gridswarm.recording.mcap.reader.iter_messages`
    count; damaged chunks go into ``damage``.

    Raises
    ------
    RecordingError
        Not a finished recording of ours, or no complete tick of states in it.
    """
    meta = read_metadata(path)
    records = iter_messages(path, kinds=("state", "event", "control/link", "ack"),
                            damage=damage)
    return Trajectory.from_records(records, meta, str(path))


def recorded_stats(
    source: str | os.PathLike[str] | Iterable[Recorded],
) -> tuple[list[bm.Stats], int]:
    """The final Stats of every process but the recorders in a recording, and how many messages
    outside the Stats are in it: the launcher's, and every process's log records (published
    on ``DROP``, so the file, not a sender's counter, says how many there are). Both go into
    ``sent_total``.

    ``source`` is a recording (``run.mcap``) or its records. The last Stats of each process
    counts.
    """
    records = iter_messages(source) if isinstance(source, str | os.PathLike) else source
    stats: dict[str, bm.Stats] = {}
    outside = 0  # messages that no process's Stats counts
    for rec in records:
        msg = rec.msg
        if msg is None:
            continue
        if msg.sender.startswith("launcher/") or isinstance(msg, bm.Log):
            outside += 1
        if isinstance(msg, bm.Stats) and msg.role != "recorder":
            stats[f"{msg.role}/{msg.id}"] = msg
    return list(stats.values()), outside
