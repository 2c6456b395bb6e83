"""The recorder's side of an agent's Output: one message on the bus, two channels in the file.

An agent sends its set points and its consensus value of a tick as one
:class:`bus.messages.Output` (one send and one wake-up fewer per agent and tick); a recording
keeps them as before, a Setpoint on ``agent/dg<i>/setpoint`` and a Consensus on
``agent/dg<i>/consensus``, byte for byte what an agent sending two messages sent, so readers,
viewers and analyses see the same typed channels. An Output that fails the checks (any of
:class:`bus.decoder.Decoder`'s, or a consensus value only partly there) is counted once and
written as it came, on the Output's own channel, as evidence.
"""

from __future__ import annotations

from bus import messages as bm

__all__ = ["OUTPUT_SUFFIX", "Item", "output_parts"]

Item = tuple[int, str, bytes, int]
"""A received sample as the recorder's inbox hands it on: ``(receive ns, key, payload,
publish ns)``."""

OUTPUT_SUFFIX = "/output"
"""How the key of an Output ends (:func:`bus.keys.output`)."""


def output_parts(out: bm.Output, key: str) -> list[tuple[str, bm.Setpoint | bm.Consensus]]:
    """The Setpoint and (if sent) the Consensus an Output received on ``key`` stands for, each
    with its key (the Output's key with ``setpoint`` / ``consensus`` for ``output``).

    Examples
    --------
    >>> out = bm.Output(run="r", tick=1, t=1e-3, sender="agent/dg2", dg=2, omega_n=314.0,
    ...                 v_n=380.0, e_v=0.5, e_w=0.0, mp_p=0.1)
    >>> [(k, type(m).__name__) for k, m in output_parts(out, "gs/r/agent/dg2/output")]
    [('gs/r/agent/dg2/setpoint', 'Setpoint'), ('gs/r/agent/dg2/consensus', 'Consensus')]
    >>> bm.encode(output_parts(out, "gs/r/agent/dg2/output")[0][1])[:38]
    b'{"type":"Setpoint","run":"r","tick":1,'
    """
    base = key[: -len("output")]
    parts: list[tuple[str, bm.Setpoint | bm.Consensus]] = [(base + "setpoint", out.setpoint())]
    c = out.consensus()
    if c is not None:
        parts.append((base + "consensus", c))
    return parts
