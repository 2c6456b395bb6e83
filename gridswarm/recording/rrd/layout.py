"""How a run's ``.rrd`` looks: colours, reference lines, the graph's drawing, the event log.

The layout decisions of :mod:`gridswarm.recording.rrd.writer` (which, with the file checks of
:mod:`gridswarm.recording.rrd.check`, alone calls the Rerun SDK), made on the data of
:mod:`gridswarm.recording.rrd.series`, without Rerun:

- one colour per DG in every view (:func:`color`), red for the relay limits
  (:data:`LIMIT_COLOR`, which no DG uses), grey for what is out of service (:data:`OFF_COLOR`);
- the horizontal lines of the references and the relay limits (:func:`reference_lines`);
- the communication graph over time (:func:`graph_frames`): DGs on a circle, pinned ones larger,
  an arrow j -> i in DG j's colour, a cut link a grey dashed line, a tripped DG and its links
  grey, redrawn at every cut, restore or trip;
- the event log in time order, each event once (:func:`event_log`).

Examples
--------
>>> import numpy as np
>>> from gridswarm.recording.rrd.series import RrdInput
>>> data = RrdInput(run="r", states=(), edges=((1, 2), (2, 1)), pins=(1,))
>>> [[n.label for n in f.nodes] for f in graph_frames(data)]
[['DG1 pinned', 'DG2']]
>>> color(1) != color(2) and LIMIT_COLOR not in (color(d) for d in range(1, 11))
True
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from gridswarm.recording.rrd.series import LinkCut, RrdEvent, RrdInput

__all__ = [
    "LIMIT_COLOR",
    "OFF_COLOR",
    "REFERENCE_COLOR",
    "RGB",
    "Arrow",
    "GraphFrame",
    "Node",
    "color",
    "event_log",
    "graph_frames",
    "reference_lines",
]

RGB = tuple[int, int, int]
"""A colour, 0-255 per channel."""


_PALETTE: tuple[RGB, ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (188, 189, 34), (23, 190, 207), (0, 0, 128), (128, 128, 0),
)  # fmt: skip
"""One colour per DG (cycled); no red (the relay limits) and no grey (out of service)."""
LIMIT_COLOR: RGB = (230, 0, 0)
"""The relay limits' lines."""
REFERENCE_COLOR: RGB = (30, 30, 30)
"""The references' lines."""
OFF_COLOR: RGB = (185, 185, 185)
"""What is out of service: a tripped DG, its links, a cut link."""


def color(dg: int) -> RGB:
    """DG ``dg``'s colour in every view (cycled over ten).

    >>> color(1), color(11) == color(1)
    ((31, 119, 180), True)
    """
    return _PALETTE[(dg - 1) % len(_PALETTE)]


def reference_lines(data: RrdInput) -> list[tuple[str, str, RGB, float]]:
    """``(entity, name, colour, value)`` of each horizontal line: references and relay limits.

    >>> [e for e, *_ in reference_lines(RrdInput(run="r", states=()))][:3]
    ['voltage/limits/low', 'voltage/limits/high', 'voltage/limits/ref']
    """
    lim = data.limits
    red, grey = LIMIT_COLOR, REFERENCE_COLOR
    return [
        ("voltage/limits/low", f"relay low {lim.v_low_pu:g} p.u.", red, lim.v_low),
        ("voltage/limits/high", f"relay high {lim.v_high_pu:g} p.u.", red, lim.v_high),
        ("voltage/limits/ref", "V_ref", grey, data.v_ref),
        ("frequency/limits/low", f"relay low {lim.omega_low:g} rad/s", red, lim.omega_low),
        ("frequency/limits/high", f"relay high {lim.omega_high:g} rad/s", red, lim.omega_high),
        ("frequency/limits/ref", "omega_ref", grey, data.omega_ref),
    ]


@dataclass(frozen=True)
class Node:
    """A DG drawn in the graph: centre, radius, colour and label."""

    position: np.ndarray
    radius: float
    color: RGB
    label: str


@dataclass(frozen=True)
class Arrow:
    """A live link drawn in the graph: origin, vector and colour."""

    origin: np.ndarray
    vector: np.ndarray
    color: RGB


@dataclass(frozen=True)
class GraphFrame:
    """The graph as drawn from simulated time ``t`` (s) on (``wall_ns``: when, if known).

    ``dashes`` are the line strips (each two points) of the cut links' dashed lines.
    """

    t: float
    wall_ns: int | None
    nodes: tuple[Node, ...]
    links: tuple[Arrow, ...]
    dashes: tuple[list[list[float]], ...]


def graph_frames(data: RrdInput) -> list[GraphFrame]:
    """The graph's drawings: at the start and at every cut, restore or trip, in time order.

    DGs sit on a circle, pinned ones drawn larger; a live link j -> i is an arrow in DG j's
    colour (grey when either end has tripped), a cut one a grey dashed line; a tripped DG is
    grey. Empty when there is no DG.
    """
    dgs = data.dgs
    if not dgs:
        return []
    pins = set(data.pins)
    pos = _node_positions(dgs)
    r_pin, r_node = 22.0, 15.0
    frames = []
    for t, wall, cut, tripped in _graph_history(data):
        nodes = tuple(
            Node(pos[d], r_pin if d in pins else r_node, OFF_COLOR if d in tripped else color(d),
                 f"DG{d}" + (" tripped" if d in tripped else " pinned" if d in pins else ""))
            for d in dgs
        )  # fmt: skip
        links: list[Arrow] = []
        dashed: list[list[list[float]]] = []
        for j, i in data.edges:
            if (j, i) in cut:
                dashed += _dashes(pos[j], pos[i])
                continue
            o, v = _arrow(pos[j], pos[i], r_pin if j in pins or i in pins else r_node)
            links.append(Arrow(o, v, OFF_COLOR if j in tripped or i in tripped else color(j)))
        frames.append(GraphFrame(t, wall, nodes, tuple(links), tuple(dashed)))
    return frames


def event_log(events: Iterable[RrdEvent]) -> list[RrdEvent]:
    """The events in time order, each once: a repeat of the same text at the same time, and a
    second report of a DG's trip (its agent's, after the plant's), are left out.

    >>> e = [RrdEvent(0.2, "trip DG5: tripped"), RrdEvent(0.1, "cut 2->3"),
    ...      RrdEvent(0.2005, "trip DG5: its agent stops"), RrdEvent(0.1, "cut 2->3")]
    >>> [x.text for x in event_log(e)]
    ['cut 2->3', 'trip DG5: tripped']
    """
    out: list[RrdEvent] = []
    seen: set[object] = set()
    for e in sorted(events, key=lambda e: e.t):
        head = e.text.split(":", 1)[0]
        key = head if head.startswith("trip ") else (round(e.t * 1e9), e.text)
        if key not in seen:
            seen.add(key)
            out.append(e)
    return out


# --------------------------------------------------------------------------------------------


def _node_positions(dgs: Sequence[int]) -> dict[int, np.ndarray]:
    n = max(len(dgs), 1)
    return {
        d: np.array([200.0 * math.sin(2 * math.pi * k / n), -200.0 * math.cos(2 * math.pi * k / n)])
        for k, d in enumerate(dgs)
    }


def _graph_history(
    data: RrdInput,
) -> list[tuple[float, int | None, frozenset[tuple[int, int]], frozenset[int]]]:
    """``(t, wall_ns, cut links, tripped DGs)`` at the start and at every change, in time order.

    The first state is at the earliest sample (its wall time is that sample's, when it has one).
    """
    t0, wall0 = 0.0, data.first_wall_ns
    firsts = [(float(s.t[0]), s.wall_ns) for s in data.states if len(s.t)]
    if firsts:
        t0, w = min(firsts, key=lambda x: x[0])
        if wall0 is None and w is not None:
            wall0 = int(w[0])
    changes = sorted(
        [(c.t, 0, c.wall_ns, c) for c in data.cuts]
        + [(tr.t, 1, tr.wall_ns, tr) for tr in data.trips],
        key=lambda x: (x[0], x[1]),
    )
    cut: frozenset[tuple[int, int]] = frozenset()
    tripped: frozenset[int] = frozenset()
    out = [(min(t0, changes[0][0]) if changes else t0, wall0, cut, tripped)]
    for t, _, wall, change in changes:
        if isinstance(change, LinkCut):
            cut = change.cut
        else:
            tripped = tripped | {change.dg}
        if out and out[-1][0] == t:
            out.pop()
        out.append((t, wall, cut, tripped))
    return out


def _arrow(a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin and vector of an arrow from node a to node b, off the node discs, shifted right.

    The shift keeps the two directions of a two-way link apart.
    """
    d = b - a
    u = d / max(float(np.hypot(*d)), 1e-9)
    shift = np.array([-u[1], u[0]]) * 6.0
    start, end = a + u * r + shift, b - u * (r + 3.0) + shift
    return start, end - start


def _dashes(a: np.ndarray, b: np.ndarray, dash: float = 10.0) -> list[list[list[float]]]:
    """Line strips that draw a dashed line from a to b."""
    length = float(np.hypot(*(b - a)))
    n = max(int(length // (2 * dash)), 1)
    u = (b - a) / max(length, 1e-9)
    return [[list(a + u * 2 * dash * k), list(a + u * (2 * dash * k + dash))] for k in range(n)]
