"""How many agents one OS process of a run hosts (``gridswarm run --agents-per-process K``).

A process of one agent pays for an interpreter, the imports (numpy, Zenoh) and a Zenoh runtime
before it computes anything: about 40 MB and 0.5 s of CPU each (``bench/scale.py``), which at
100 DGs on two cores is most of the start-up and of the memory. So a large run hosts several
agents per process (:mod:`agents.host`: one Zenoh session per process, each agent still with its
own token, publishers, subscribers, decoder and link models; in lockstep one thread steps them
all), and the processes are :func:`host_groups`: the agents in
DG order, split evenly into ``ceil(N / K)`` processes of at most K each. A host process is one
child of the launcher (:class:`gridswarm.run.children.Child` with its ``dgs``), started, watched,
restarted (``--restart``: all its agents rejoin) and stopped as one.

:func:`agents_per_process` checks K or picks it: one agent per process up to
:data:`ONE_PER_PROCESS_UP_TO` agents (the paper's systems run as before), beyond that
``ceil(N / (PROCESSES_PER_CORE * cores))``, i.e. about two processes per core. A secured run
hosts one agent per process: each process logs in with its own member's credentials.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence

from gridswarm.exceptions import UsageError

__all__ = ["ONE_PER_PROCESS_UP_TO", "PEERS_UP_TO", "PROCESSES_PER_CORE", "agents_per_process",
           "bus_mode", "child_name", "dg_list", "host_groups", "who"]  # fmt: skip

log = logging.getLogger(__name__)

ONE_PER_PROCESS_UP_TO = 10
"""Up to this many agents, the default is one agent per process."""

PROCESSES_PER_CORE = 2
"""Beyond it, the default spreads the agents over about this many processes per core."""

PEERS_UP_TO = 20
"""Up to this many agents the processes join as peers by default (direct links: at N = 20 a
tick took half the time it took through the router); beyond, as clients of the router. A peer
links to every other peer, and at N = 50 on this loaded 2-core machine the mesh of 52 sessions
did not come up: leases ran out, the plant did not answer its queries within 10 s."""


def bus_mode(requested: str | None, n_agents: int) -> str | None:
    """The bus mode the run's processes join with: ``requested``, or client beyond
    :data:`PEERS_UP_TO` agents (None: the default, peer).

    >>> bus_mode(None, 20), bus_mode(None, 21), bus_mode("peer", 100)
    (None, 'client', 'peer')
    """
    if requested is None and n_agents > PEERS_UP_TO:
        log.info("%d agents: the processes join the router as clients (a mesh of peers "
                 "grows as N squared); --bus-mode peer to override", n_agents)
        return "client"
    return requested


def agents_per_process(requested: int | None, n_agents: int, *, secured: bool = False,
                       cores: int | None = None) -> int:  # fmt: skip
    """K checked (UsageError naming the flag), or picked when ``requested`` is None.

    >>> agents_per_process(None, 5, cores=2), agents_per_process(None, 100, cores=2)
    (1, 25)
    >>> agents_per_process(21, 20)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.UsageError: --agents-per-process 21: expected 1 to 20 (the agents ...)
    """
    if requested is not None:
        if not 1 <= requested <= max(n_agents, 1):
            raise UsageError(f"--agents-per-process {requested}: expected 1 to {n_agents} "
                             "(the agents this run starts)")  # fmt: skip
        if secured and requested > 1:
            raise UsageError(f"--agents-per-process {requested}: a secured run hosts one agent "
                             "per process (each logs in with its own credentials)")  # fmt: skip
        return requested
    if secured or n_agents <= ONE_PER_PROCESS_UP_TO:
        return 1
    cores = cores or os.cpu_count() or 1
    return max(1, math.ceil(n_agents / (PROCESSES_PER_CORE * cores)))


def host_groups(dgs: Sequence[int], k: int) -> list[tuple[int, ...]]:
    """The DGs of each host process: ``dgs`` in order, in ``ceil(N / k)`` even groups.

    >>> host_groups([1, 2, 3, 4, 5], 2)
    [(1, 2), (3, 4), (5,)]
    >>> host_groups(range(1, 21), 6)
    [(1, 2, 3, 4, 5), (6, 7, 8, 9, 10), (11, 12, 13, 14, 15), (16, 17, 18, 19, 20)]
    """
    dgs = list(dgs)
    if not dgs:
        return []
    n = math.ceil(len(dgs) / max(k, 1))
    size, extra = divmod(len(dgs), n)
    groups, at = [], 0
    for i in range(n):
        step = size + (i < extra)
        groups.append(tuple(dgs[at:at + step]))
        at += step
    return groups


def child_name(group: Sequence[int]) -> str:
    """The launcher's name of a host process (and of its log): ``agent-dg3`` for one agent as
    before, ``agents-dg1-5`` for several.

    >>> child_name([3]), child_name([1, 2, 3]), child_name([1, 3])
    ('agent-dg3', 'agents-dg1-3', 'agents-dg1_3')
    """
    if len(group) == 1:
        return f"agent-dg{group[0]}"
    if list(group) == list(range(group[0], group[-1] + 1)):
        return f"agents-dg{group[0]}-{group[-1]}"
    return "agents-dg" + "_".join(map(str, group))


def who(name: str, group: Sequence[int]) -> str:
    """How the launcher names an agent process in a line: with its DGs when it hosts several.

    >>> who("agent-dg3", [3]), who("agents-dg3-4", [3, 4])
    ('agent-dg3', 'agents-dg3-4 (the agents of DGs 3, 4)')
    """
    if len(group) <= 1:
        return name
    return f"{name} (the agents of DGs {', '.join(map(str, group))})"


def dg_list(group: Sequence[int]) -> str:
    """``--dg`` of a host process (:func:`agents.host.parse_dgs` reads it).

    >>> dg_list([3]), dg_list([1, 2, 3]), dg_list([1, 3])
    ('3', '1-3', '1,3')
    """
    if len(group) > 2 and list(group) == list(range(group[0], group[-1] + 1)):
        return f"{group[0]}-{group[-1]}"
    return ",".join(map(str, group))
