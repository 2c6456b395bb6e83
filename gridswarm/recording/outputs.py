"""The recorder's side of an agent's Output: one message on the bus, two channels in the file.

An agent sends its set points and its consensus value of a tick as one
:class:`bus.messages.Output` (one send and one wake-up fewer per agent and tick); a recording
keeps them as before, a Setpoint on ``agent/dg<i>/setpoint`` and a Consensus on
``agent/dg<i>/consensus``, so readers, viewers and analyses see the same typed channels.
"""

from __future__ import annotations

import msgspec

from bus import messages as bm

__all__ = ["OUTPUT_SUFFIX", "Item", "split_output"]

Item = tuple[int, str, bytes, int]
"""A received sample as the recorder's inbox hands it on: ``(receive ns, key, payload,
publish ns)``."""

OUTPUT_SUFFIX = "/output"
"""How the key of an Output ends (:func:`bus.keys.output`)."""


def split_output(item: Item) -> list[Item]:
    """An agent's :class:`bus.messages.Output` as the Setpoint and Consensus it stands for.

    Each part goes to its own typed channel (the key's ``setpoint`` and ``consensus``, with the
    DG of the key, not of the payload: a forged one is then caught by the part's checks) with
    the Output's times; the parts are byte for byte what an agent sending two messages would
    have sent. A payload that is not a whole Output (not JSON, not the type, a consensus value
    only partly there) stays as it came, on the Output's own channel, where the writer and the
    decoder treat it as any bad message (written as evidence, counted, never used).

    Examples
    --------
    >>> out = bm.Output(run="r", tick=1, t=1e-3, sender="agent/dg2", dg=2, omega_n=314.0,
    ...                 v_n=380.0, e_v=0.5, e_w=0.0, mp_p=0.1)
    >>> parts = split_output((5, "gs/r/agent/dg2/output", bm.encode(out), 4))
    >>> [(key, bm.TYPES[msgspec.json.decode(data)["type"]].__name__) for _, key, data, _ in parts]
    [('gs/r/agent/dg2/setpoint', 'Setpoint'), ('gs/r/agent/dg2/consensus', 'Consensus')]
    >>> msgspec.json.decode(parts[0][2]) == msgspec.json.decode(bm.encode(out.setpoint()))
    True
    >>> split_output((5, "gs/r/agent/dg2/output", b"{", 4))[0][1]
    'gs/r/agent/dg2/output'
    """
    now, key, data, pub = item
    try:
        out = _OUTPUT_DECODER.decode(data)
    except msgspec.DecodeError:
        return [item]
    if out.partial:
        return [item]
    base = key[: -len("output")]
    parts = [(now, base + "setpoint", bm.encode(out.setpoint()), pub)]
    c = out.consensus()
    if c is not None:
        parts.append((now, base + "consensus", bm.encode(c), pub))
    return parts


_OUTPUT_DECODER = msgspec.json.Decoder(bm.Output)
