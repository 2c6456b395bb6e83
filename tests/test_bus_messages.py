"""Messages on the wire: exact round trips, schemas that match, and a decoder that never raises.

Struct --encode--> JSON bytes --Decoder.decode--> the same Struct, or None (counted, logged)
                       |
                       +--jsonschema (an independent validator)--> valid against schema(type)
"""

import json
import logging
import math

import jsonschema
import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import keys
from bus.messages import (
    TYPES,
    Clock,
    Consensus,
    Control,
    Decoder,
    Event,
    LinkCommand,
    Log,
    LogTime,
    Setpoint,
    State,
    Stats,
    encode,
    schema,
    schema_json,
    schema_name,
    type_for_key,
)

RUN = "run-1"
N_DG = 5
finite = st.floats(allow_nan=False, allow_infinity=False)
small = st.integers(min_value=0, max_value=10**6)
dg = st.integers(min_value=1, max_value=N_DG)
counts = st.dictionaries(st.text(max_size=8), st.integers(min_value=0, max_value=10**9), max_size=4)


def header(**kw):
    return {
        "run": st.just(RUN),
        "tick": small,
        "t": st.floats(min_value=0, max_value=1e6),
        "sender": st.text(min_size=1, max_size=20),
        **kw,
    }


STRATEGIES = {
    State: st.builds(
        State,
        **header(
            dg=dg,
            v_od=finite,
            v_oq=finite,
            omega=finite,
            p=finite,
            q=finite,
            i_od=finite,
            i_oq=finite,
            tripped=st.booleans(),
        ),
    ),
    Consensus: st.builds(Consensus, **header(dg=dg, e_v=finite, e_w=finite, mp_p=finite)),
    Setpoint: st.builds(Setpoint, **header(dg=dg, omega_n=finite, v_n=finite)),
    Clock: st.builds(Clock, **header(phase=st.sampled_from(["start", "tick", "end"]))),
    Event: st.builds(
        Event,
        **header(
            kind=st.text(max_size=10),
            dg=st.none() | dg,
            link=st.none() | st.just("2->3"),
            value=st.none() | finite,
            text=st.text(max_size=30),
        ),
    ),
    LinkCommand: st.builds(
        LinkCommand,
        **header(
            action=st.sampled_from(["cut", "restore", "loss", "delay"]),
            src=st.just(keys.ANY) | st.integers(0, N_DG),
            dst=st.just(keys.ANY) | dg,
            value=st.none() | st.floats(0, 1),
        ),
    ),
    Control: st.builds(
        Control, **header(action=st.sampled_from(["start", "stop"]), text=st.text(max_size=10))
    ),
    Stats: st.builds(
        Stats,
        **header(
            role=st.just("agent"),
            id=st.just("dg1"),
            sent=counts,
            received=counts,
            rejected=counts,
            dropped=counts,
            delayed=counts,
            late=counts,
            missed=small,
        ),
    ),
}
STRATEGIES[Log] = st.builds(
    Log,
    **header(
        timestamp=st.builds(LogTime, sec=small, nsec=st.integers(0, 999_999_999)),
        level=st.integers(1, 5),
        message=st.text(max_size=30),
        name=st.text(max_size=10),
        file=st.text(max_size=10),
        line=small,
    ),
)
any_message = st.one_of(*STRATEGIES.values())


def test_every_type_has_a_strategy_and_a_schema():
    assert set(STRATEGIES) == set(TYPES.values())
    for name, tp in TYPES.items():
        assert schema(tp)["title"] == name
        assert schema_name(tp) == ("foxglove.Log" if tp is Log else f"gridswarm.{name}")
        assert json.loads(schema_json(tp)) == schema(tp)
        assert jsonschema.validators.validator_for(schema(tp)) is jsonschema.Draft202012Validator
        jsonschema.Draft202012Validator.check_schema(schema(tp))


@given(msg=any_message)
def test_round_trip_is_exact(msg):
    dec = Decoder(RUN, n_dg=N_DG)
    back = dec.decode(encode(msg), type(msg))
    assert back == msg
    assert encode(back) == encode(msg)
    assert dec.rejected == {}


@given(x=finite)
def test_floats_round_trip_bit_for_bit(x):
    msg = Setpoint(run=RUN, tick=1, t=1e-3, sender="agent/dg1", dg=1, omega_n=x, v_n=-x)
    back = Decoder(RUN).decode(encode(msg), Setpoint)
    assert math.copysign(1, back.omega_n) == math.copysign(1, x)
    assert back.omega_n.hex() == x.hex()


@given(msg=any_message)
def test_schema_validates_encoded_messages(msg):
    _validate(json.loads(encode(msg)), schema(type(msg)))


def test_schema_refuses_what_the_decoder_refuses():
    s = schema(State)
    good = json.loads(encode(_state()))
    for bad in (
        {**good, "dg": 0},
        {**good, "extra": 1},
        {**good, "type": "Setpoint"},
        {k: v for k, v in good.items() if k != "omega"},
        {**good, "tick": -1},
    ):
        with pytest.raises(jsonschema.ValidationError):
            _validate(bad, s)


def test_type_for_key():
    assert type_for_key(keys.state(RUN, 1)) is State
    assert type_for_key(keys.consensus(RUN, 1)) is Consensus
    assert type_for_key(keys.setpoint(RUN, 1)) is Setpoint
    assert type_for_key(keys.clock(RUN)) is Clock
    assert type_for_key(keys.event(RUN)) is Event
    assert type_for_key(keys.link(RUN)) is LinkCommand
    assert type_for_key(keys.stop(RUN)) is Control
    assert type_for_key(keys.stats(RUN, "plant", "main")) is Stats
    assert type_for_key(keys.alive(RUN, "plant", "main")) is None
    assert type_for_key("somewhere/else") is None


def _state(**kw):
    fields = dict(
        run=RUN,
        tick=10,
        t=0.01,
        sender="plant/main",
        dg=2,
        v_od=380.0,
        v_oq=0.1,
        omega=314.16,
        p=1e4,
        q=2e3,
        i_od=10.0,
        i_oq=-1.0,
    )
    return State(**{**fields, **kw})


def _raw(**kw):
    return json.dumps({**json.loads(encode(_state())), **kw}).encode()


BAD = {
    "malformed JSON": [b"", b"{", b"\xff\xfe", b"nul", b'{"run": }'],
    "wrong type": [
        encode(
            Consensus(run=RUN, tick=1, t=0.0, sender="agent/dg1", dg=1, e_v=0.0, e_w=0.0, mp_p=0.0)
        )
    ],
    "invalid field": [
        b"[1]",
        b"42",
        b"[1,2",
        _raw(dg=0),
        _raw(dg=True),
        _raw(omega=None),
        _raw(omega="1"),
        _raw(extra=1),
        _raw(tick=-3),
        _raw(tick=1.5),
        encode(_state()).replace(b"314.16", b"1e999"),
    ],
    "wrong run": [_raw(run="other")],
    "no such DG": [_raw(dg=N_DG + 1)],
    "tick out of window": [_raw(tick=10**9)],
}


# the bad messages that are JSON; 1e999 reads back as inf, which JSON Schema's "number"
# allows: only the decoder refuses it
SCHEMA_BAD = [d for d in BAD["invalid field"] + BAD["wrong type"]
              if d != b"[1,2" and b"1e999" not in d]  # fmt: skip


@pytest.mark.parametrize("data", SCHEMA_BAD)
def test_schema_refuses_what_the_decoder_finds_invalid(data):
    with pytest.raises(jsonschema.ValidationError):
        _validate(json.loads(data), schema(State))


@pytest.mark.parametrize("reason", sorted(BAD))
def test_decoder_rejects_each_kind_of_bad_message(reason, caplog):
    dec = Decoder(RUN, n_dg=N_DG, window=1000)
    dec.now = 10
    with caplog.at_level(logging.WARNING, logger="bus.messages"):
        for data in BAD[reason]:
            assert dec.decode(data, State) is None
    assert dec.reasons == {reason: len(BAD[reason])}
    assert sum(dec.rejected.values()) == len(BAD[reason])
    assert len(caplog.records) == len(dec.rejected)  # once per sender
    assert dec.received == 0


def test_non_finite_floats_are_rejected():
    dec = Decoder(RUN, n_dg=N_DG)
    assert dec.decode(encode(_state(omega=float("nan"))), State) is None  # NaN goes out as null
    assert dec.decode(encode(_state(p=float("inf"))), State) is None
    huge = encode(_state(p=1.5)).replace(b'"p":1.5', b'"p":1e999')  # beyond the float range
    assert dec.decode(huge, State) is None
    assert dec.reasons == {"invalid field": 3}


def test_key_must_agree_with_payload():
    dec = Decoder(RUN, n_dg=N_DG)
    data = encode(_state(dg=2))
    assert dec.decode(data, State, key=keys.state(RUN, 2)) is not None
    assert dec.decode(data, State, key=keys.state(RUN, 3)) is None
    assert dec.decode(data, State, key=keys.setpoint(RUN, 2)) is None
    assert dec.decode(data, State, key="gs/other/plant/dg2/state") is None
    assert dec.decode_key(data, keys.state(RUN, 2)) == _state(dg=2)
    assert dec.decode_key(data, keys.config(RUN)) is None
    assert dec.reasons == {"key mismatch": 3, "unknown key": 1}


def test_rejects_are_counted_per_sender_and_logged_once(caplog):
    dec = Decoder(RUN, n_dg=N_DG)
    with caplog.at_level(logging.WARNING, logger="bus.messages"):
        for _ in range(3):
            dec.decode(_raw(run="x", sender="agent/dg4"), State)
        dec.decode(_raw(run="x", sender="agent/dg5"), State)
        dec.decode(b"garbage", State, key="gs/run-1/plant/dg1/state")
    assert dec.rejected == {"agent/dg4": 3, "agent/dg5": 1, "gs/run-1/plant/dg1/state": 1}
    assert len(caplog.records) == 3


def test_window_and_bad_type():
    dec = Decoder(RUN, n_dg=N_DG, window=5)
    assert dec.decode(encode(_state(tick=1000)), State) is not None  # no `now`: no window
    dec.now = 1000
    assert dec.decode(encode(_state(tick=1005)), State) is not None
    assert dec.decode(encode(_state(tick=994)), State) is None
    with pytest.raises(ValueError, match="message type"):
        dec.decode(b"{}", dict)


def test_link_command_ends_are_checked():
    dec = Decoder(RUN, n_dg=3)
    cmd = dict(run=RUN, tick=0, t=0.0, sender="cli/link", action="cut")
    assert dec.decode(encode(LinkCommand(**cmd, src=0, dst=3)), LinkCommand) is not None
    every = LinkCommand(**cmd, src=keys.ANY, dst=keys.ANY)
    assert dec.decode(encode(every), LinkCommand) is not None
    assert dec.decode(encode(LinkCommand(**cmd, src=4, dst=1)), LinkCommand) is None


@given(data=st.binary(max_size=300), tp=st.sampled_from(sorted(TYPES.values(), key=str)))
def test_decoder_never_raises_on_random_bytes(data, tp):
    dec = Decoder(RUN, n_dg=N_DG)
    out = dec.decode(data, tp)
    assert out is None or isinstance(out, tp)
    assert dec.received + sum(dec.rejected.values()) == 1


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=10,
)


@given(msg=any_message, field=st.text(max_size=10), value=json_values)
def test_decoder_never_raises_on_mutated_fields(msg, field, value):
    obj = json.loads(encode(msg))
    obj[field] = value  # a new field, or one of the known ones
    dec = Decoder(RUN, n_dg=N_DG)
    dec.now = msg.tick
    out = dec.decode(msgspec.json.encode(obj), type(msg), key=None)
    assert out is None or isinstance(out, type(msg))
    if out is not None:
        assert out.run == RUN
        assert all(
            not isinstance(v, float) or math.isfinite(v)
            for v in msgspec.structs.asdict(out).values()
        )


@given(msg=any_message, which=st.data())
def test_decoder_never_raises_on_replaced_known_fields(msg, which):
    obj = json.loads(encode(msg))
    field = which.draw(st.sampled_from(sorted(obj)))
    obj[field] = which.draw(json_values)
    dec = Decoder(RUN, n_dg=N_DG)
    out = dec.decode(msgspec.json.encode(obj), type(msg))
    assert out is None or isinstance(out, type(msg))


def _validate(value, s):
    """Validate ``value`` against schema ``s`` with jsonschema, for the draft ``s`` declares."""
    jsonschema.validators.validator_for(s)(s).validate(value)
