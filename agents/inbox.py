"""What an agent's tick waits for: its own state and its in-neighbours' consensus messages.

The agent's loop (:mod:`agents.process`) puts in the states and consensus messages it reads
from its FIFO channels; liveliness, link commands and the stop come from Zenoh callbacks under
the lock (:class:`bus.inbox.Inbox`). :meth:`AgentInbox.ready` says when tick ``want`` can be
computed: in lockstep, once the state of tick k and the consensus of tick k - 1 from every
in-neighbour that is alive and running are in; in realtime, once any new state is in; at once
when the run stops. No Zenoh here: the rules are tested on their own.

Examples
--------
>>> from bus.messages import Consensus, State
>>> inbox = AgentInbox(in_neighbours=(2,), lockstep=True)
>>> inbox.want = 1
>>> inbox.put_state(State(run="r", tick=1, t=1e-3, sender="plant/main", dg=1, v_od=380.0,
...                       v_oq=0.0, omega=314.0, p=0.0, q=0.0, i_od=0.0, i_oq=0.0))
>>> inbox.ready()  # DG2's consensus of tick 0 is missing
False
>>> inbox.put_consensus(Consensus(run="r", tick=0, t=0.0, sender="agent/dg2", dg=2,
...                               e_v=0.0, e_w=0.0, mp_p=0.0))
>>> inbox.ready(), [c.dg for _, c in inbox.take_arrivals(1)]
(True, [2])
"""

from __future__ import annotations

import time

from bus.inbox import Inbox
from bus.messages import Consensus, LinkCommand, Output, State

__all__ = ["AgentInbox"]


class AgentInbox(Inbox):
    """What arrived for an agent; its loop waits on it for one tick's inputs.

    Parameters
    ----------
    in_neighbours : tuple of int
        The DGs whose consensus the agent takes in.
    lockstep : bool
        Lockstep (wait for every live neighbour) or realtime (compute on every new state).

    Attributes
    ----------
    want : int
        The tick waited for.
    newest : dict of int to int
        Per in-neighbour, the newest tick of a consensus message that arrived.
    silent : set of int
        In-neighbours not alive (or done): not waited for.
    commands : list of LinkCommand
        Live link commands not applied yet.
    """

    def __init__(self, in_neighbours: tuple[int, ...], lockstep: bool) -> None:
        super().__init__()
        self.lockstep = lockstep
        self.in_neighbours = in_neighbours
        self.states: dict[int, State] = {}
        self.arrivals: list[tuple[float, Consensus]] = []
        self.newest: dict[int, int] = {}
        self.silent: set[int] = set()
        self.commands: list[LinkCommand] = []
        self.want = 0

    def ready(self) -> bool:
        """Whether tick ``want`` can be computed (called with the lock held)."""
        if self.stopped:
            return True
        if not self.has_state():
            return False
        if not self.lockstep:
            return True
        return not self.missing()

    def missing(self) -> list[int]:
        """The live in-neighbours whose consensus of tick ``want - 1`` is not in yet."""
        need = self.want - 1
        if need < 0:
            return []
        return [j for j in self.in_neighbours
                if self.newest.get(j, -1) < need and j not in self.silent]  # fmt: skip

    def has_state(self) -> bool:
        """Lockstep: the state of tick ``want`` is here; realtime: any new state is."""
        return self.want in self.states if self.lockstep else bool(self.states)

    def pop_state(self) -> State:
        """Lockstep: the state of tick ``want``; realtime: the newest (older ones are skipped)."""
        if self.lockstep:
            return self.states.pop(self.want)
        state = self.states[max(self.states)]
        self.states.clear()
        return state

    def put_state(self, state: State) -> None:
        """Take in a state (the loop's thread)."""
        if not self.lockstep and state.tick < self.want:
            return  # realtime: older than what was computed already
        self.states[state.tick] = state

    def put_consensus(self, m: Consensus | Output) -> None:
        """Take in a neighbour's consensus value (the loop's thread): a Consensus, or the
        consensus part of its Output (one without a consensus value is nothing to take in)."""
        c = m.consensus() if isinstance(m, Output) else m
        if c is None:
            return
        self.arrivals.append((time.monotonic(), c))
        if c.tick > self.newest.get(c.dg, -1):
            self.newest[c.dg] = c.tick

    def take_arrivals(self, tick: int) -> list[tuple[float, Consensus]]:
        """Remove and return the consensus messages to take in at ``tick`` (lock held).

        Lockstep: those sampled before ``tick`` (a neighbour that is already one tick ahead
        keeps its newer message for the next tick, so what is taken in never depends on
        timing); realtime: all.
        """
        if not self.lockstep:
            out, self.arrivals = self.arrivals, []
            return out
        out = [a for a in self.arrivals if a[1].tick < tick]
        self.arrivals = [a for a in self.arrivals if a[1].tick >= tick]
        return out

    def take_commands(self) -> list[LinkCommand]:
        """Remove and return the link commands not applied yet (any thread)."""
        with self.cond:
            out, self.commands = self.commands, []
        return out

    def put_command(self, cmd: LinkCommand) -> None:
        """Queue a live link command (a callback)."""
        with self.cond:
            self.commands.append(cmd)

    def set_silent(self, j: int, silent: bool) -> None:
        """Note in-neighbour ``j`` as gone (``silent``) or back (a callback)."""
        with self.cond:
            if silent:
                self.silent.add(j)
            else:
                self.silent.discard(j)
            if self.ready():
                self.cond.notify()
