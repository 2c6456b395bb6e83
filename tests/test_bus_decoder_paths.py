r"""The decoder's per-tick path and its full path accept and reject the same messages.

::

    payload --msgspec--> message --(State, Consensus, Setpoint on its exact key)--> _passes
                                    |                                  yes: accepted |  no
                                    \--(anything else)--------------> Decoder.check <--/

A state, consensus or set point on its own key is checked against what the key says once per
key; whatever fails there goes down the full check, which counts the reason. So every bad
message below gets the same verdict and the same reason as the full check alone gives it.
"""

from __future__ import annotations

import msgspec
import pytest

from bus import messages as bm
from bus.decoder import Decoder

RUN = "paths"
TS = 1e-3


def _consensus(**over: object) -> bm.Consensus:
    fields: dict = {"run": RUN, "tick": 100, "t": 100 * TS, "sender": "agent/dg2", "dg": 2,
                    "e_v": 0.5, "e_w": 0.01, "mp_p": 0.03}  # fmt: skip
    fields.update(over)
    return bm.Consensus(**fields)


def _state(**over: object) -> bm.State:
    fields: dict = {"run": RUN, "tick": 100, "t": 100 * TS, "sender": "plant/main", "dg": 3,
                    "v_od": 380.0, "v_oq": 0.1, "omega": 314.0, "p": 1e3, "q": 10.0,
                    "i_od": 1.0, "i_oq": 0.0}  # fmt: skip
    fields.update(over)
    return bm.State(**fields)


CASES = [
    ("good consensus", _consensus(), "gs/paths/agent/dg2/consensus"),
    ("good state", _state(), "gs/paths/plant/dg3/state"),
    ("wrong run", _consensus(run="other"), "gs/paths/agent/dg2/consensus"),
    ("key of another run", _consensus(), "gs/other/agent/dg2/consensus"),
    ("wrong sender", _consensus(sender="agent/dg4"), "gs/paths/agent/dg2/consensus"),
    ("state from an agent", _state(sender="agent/dg3"), "gs/paths/plant/dg3/state"),
    ("wrong dg", _consensus(dg=3), "gs/paths/agent/dg2/consensus"),
    ("no such dg", _consensus(dg=9, sender="agent/dg9"), "gs/paths/agent/dg9/consensus"),
    ("time off its tick", _consensus(t=0.2), "gs/paths/agent/dg2/consensus"),
    ("far ahead", _consensus(tick=5000, t=5.0), "gs/paths/agent/dg2/consensus"),
    ("beyond the last tick", _consensus(tick=150, t=0.15), "gs/paths/agent/dg2/consensus"),
    ("on a set point key", _consensus(), "gs/paths/agent/dg2/setpoint"),
    ("a key not ours", _consensus(), "gs/paths/nothing/here"),
]


def _decoder() -> Decoder:
    return Decoder(RUN, n_dg=5, ts=TS, now=100, last=120)


@pytest.mark.parametrize(("what", "message", "key"), CASES, ids=[c[0] for c in CASES])
def test_same_verdict_and_reason(what: str, message: bm.Message, key: str) -> None:
    data = bm.encode(message)
    fast, full = _decoder(), _decoder()
    got = fast.decode(data, type(message), key=key)
    want = full.check(msgspec.json.decode(data, type=type(message)), key=key, data=data)
    assert got == want
    assert dict(fast.reasons) == dict(full.reasons)
    assert fast.rejected == full.rejected
    assert (fast.received, fast.now) == (full.received, full.now)
    assert (got is None) == (what not in ("good consensus", "good state"))


def test_the_key_is_judged_again_when_n_dg_changes() -> None:
    """The plant learns the number of DGs after its decoder exists: a cached key follows."""
    dec = Decoder(RUN, ts=TS, now=100)
    sp = bm.Setpoint(run=RUN, tick=100, t=0.1, sender="agent/dg4", dg=4, omega_n=314.0,
                     v_n=380.0)  # fmt: skip
    data, key = bm.encode(sp), "gs/paths/agent/dg4/setpoint"
    assert dec.decode(data, bm.Setpoint, key=key) == sp
    dec.n_dg = 3
    assert dec.decode(data, bm.Setpoint, key=key) is None
    assert dict(dec.reasons) == {"no such DG": 1}


def test_window_follows_the_ticks_taken_in() -> None:
    """Each accepted message moves ``now`` up, on the per-tick path as on the full one."""
    dec = Decoder(RUN, n_dg=5, ts=TS, now=0)
    key = "gs/paths/agent/dg2/consensus"
    for tick in (1, 50, 99, 150):
        assert dec.decode(bm.encode(_consensus(tick=tick, t=tick * TS)), bm.Consensus,
                          key=key) is not None  # fmt: skip
    assert dec.now == 150
    late = _consensus(tick=150 + 200, t=(150 + 200) * TS)  # more than AHEAD ticks ahead
    assert dec.decode(bm.encode(late), bm.Consensus, key=key) is None
    assert dict(dec.reasons) == {"tick out of window": 1}
