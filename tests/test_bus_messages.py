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
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import keys
from bus.decoder import Decoder
from bus.messages import (
    I_MAX,
    P_MAX,
    TYPES,
    V_MAX,
    W_MAX,
    Clock,
    Consensus,
    Control,
    Event,
    LinkAck,
    LinkCommand,
    Log,
    LogTime,
    Output,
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
volts, rad_s = st.floats(-V_MAX, V_MAX), st.floats(-W_MAX, W_MAX)
power, amps = st.floats(-P_MAX, P_MAX), st.floats(-I_MAX, I_MAX)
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
            v_od=volts,
            v_oq=volts,
            omega=rad_s,
            p=power,
            q=power,
            i_od=amps,
            i_oq=amps,
            tripped=st.booleans(),
        ),
    ),
    Consensus: st.builds(Consensus, **header(dg=dg, e_v=volts, e_w=rad_s, mp_p=rad_s)),
    Setpoint: st.builds(Setpoint, **header(dg=dg, omega_n=rad_s, v_n=volts)),
    Output: st.one_of(  # a consensus value is all three numbers or none
        st.builds(Output, **header(dg=dg, omega_n=rad_s, v_n=volts)),
        st.builds(Output, **header(dg=dg, omega_n=rad_s, v_n=volts, e_v=volts, e_w=rad_s,
                                   mp_p=rad_s)),
    ),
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
            value=st.floats(0, 1),  # loss and delay need one
            id=st.text(max_size=64),
        ),
    ),
    LinkAck: st.builds(
        LinkAck,
        **header(
            command=st.text(max_size=64),
            action=st.sampled_from(["cut", "restore", "loss", "delay"]),
            src=st.just(keys.ANY) | st.integers(0, N_DG),
            dst=st.just(keys.ANY) | dg,
            links=st.lists(st.just("2->3"), max_size=3),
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


@given(x=volts)
def test_floats_round_trip_bit_for_bit(x):
    msg = Setpoint(run=RUN, tick=1, t=1e-3, sender="agent/dg1", dg=1, omega_n=x, v_n=-x)
    back = Decoder(RUN).decode(encode(msg), Setpoint)
    assert math.copysign(1, back.omega_n) == math.copysign(1, x)
    assert back.omega_n.hex() == x.hex()


@settings(deadline=None)  # a type's first example builds its schema: no timing in tests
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
    assert type_for_key(keys.output(RUN, 1)) is Output
    assert type_for_key(keys.clock(RUN)) is Clock
    assert type_for_key(keys.event(RUN, "agent", "dg1")) is Event
    assert type_for_key(f"gs/{RUN}/event") is None  # every event is on its member's key
    assert type_for_key(keys.link(RUN)) is LinkCommand
    assert type_for_key(keys.ack(RUN, "agent", "dg2")) is LinkAck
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
        _raw(dg=True),
        _raw(omega=None),
        _raw(omega="1"),
        _raw(extra=1),
        _raw(tick=1.5),
        encode(_state()).replace(b"314.16", b"1e999"),
    ],
    "out of range": [
        _raw(dg=0),
        _raw(tick=-3),
        _raw(v_od=1e300),
        _raw(v_oq=-V_MAX * 1.01),
        _raw(omega=W_MAX * 2),
        _raw(p=1e12),
        _raw(q=-1e12),
        _raw(i_od=I_MAX * 10),
    ],
    "wrong run": [_raw(run="other")],
    "no such DG": [_raw(dg=N_DG + 1)],
    "tick out of window": [_raw(tick=10**9, t=10**9 * 1e-3), _raw(tick=11 + 101, t=0.112)],
    "time does not match tick": [_raw(t=0.0), _raw(t=1e6), _raw(t=0.0100001)],
    "wrong sender": [_raw(sender="agent/dg2"), _raw(sender="x" * 1000)],
    "wrong DG": [_raw(dg=3)],
    "too large": [_raw(text="x" * (1 << 16))],
}
KEY = keys.state(RUN, 2)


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
    dec = Decoder(RUN, n_dg=N_DG, ts=1e-3, now=11)
    with caplog.at_level(logging.WARNING, logger="bus.messages"):
        for data in BAD[reason]:
            assert dec.decode(data, State, key=KEY) is None
    assert dec.reasons == {reason: len(BAD[reason])}
    assert dec.rejected == {"plant/main": len(BAD[reason])}  # the key's owner, whatever it says
    assert len(caplog.records) == 1  # once per owner ...
    assert len(caplog.records[0].getMessage()) < 600  # ... and short, even for 1 MB
    assert dec.received == 0
    assert dec.decode(encode(_state()), State, key=KEY) == _state()  # and it goes on


def test_non_finite_floats_are_rejected():
    dec = Decoder(RUN, n_dg=N_DG)
    assert dec.decode(encode(_state(omega=float("nan"))), State) is None  # NaN goes out as null
    assert dec.decode(encode(_state(p=float("inf"))), State) is None
    huge = encode(_state(p=1.5)).replace(b'"p":1.5', b'"p":1e999')  # beyond the float range
    assert dec.decode(huge, State) is None
    assert dec.reasons == {"invalid field": 3}


def test_ranges_are_in_the_schema():
    props = schema(Consensus)["properties"]
    assert props["e_v"]["maximum"] == V_MAX and props["e_v"]["minimum"] == -V_MAX
    assert schema(State)["properties"]["p"]["maximum"] == P_MAX


def test_key_must_agree_with_payload():
    dec = Decoder(RUN, n_dg=N_DG)
    data = encode(_state(dg=2))
    assert dec.decode(data, State, key=keys.state(RUN, 2)) is not None
    assert dec.decode(data, State, key=keys.state(RUN, 3)) is None
    assert dec.decode(data, State, key=keys.setpoint(RUN, 2)) is None
    assert dec.decode(data, State, key="gs/other/plant/dg2/state") is None
    assert dec.decode_key(data, keys.state(RUN, 2)) == _state(dg=2)
    assert dec.decode_key(data, keys.config(RUN)) is None
    assert dec.reasons == {"key mismatch": 2, "wrong DG": 1, "unknown key": 1}


def test_sender_must_be_the_keys_owner():
    dec = Decoder(RUN, n_dg=N_DG)
    sp = Setpoint(run=RUN, tick=1, t=1e-3, sender="agent/dg2", dg=2, omega_n=314.0, v_n=380.0)
    assert dec.decode(encode(sp), Setpoint, key=keys.setpoint(RUN, 2)) == sp
    forged = msgspec.structs.replace(sp, sender="agent/dg3")
    assert dec.decode(encode(forged), Setpoint, key=keys.setpoint(RUN, 2)) is None
    # the plant answers a query on an agent's key: the caller names who must have sent it
    answer = msgspec.structs.replace(sp, sender="plant/main")
    assert dec.decode(encode(answer), Setpoint, key=keys.setpoint(RUN, 2)) is None
    got = dec.decode(encode(answer), Setpoint, key=keys.setpoint(RUN, 2), owner=keys.PLANT_MEMBER)
    assert got == answer
    stop = Control(run=RUN, tick=0, t=0.0, sender="agent/dg1", action="stop")
    assert dec.decode(encode(stop), Control, key=keys.stop(RUN)) is None
    assert dec.rejected == {"agent/dg2": 2, "launcher/main": 1}
    ev = Event(run=RUN, tick=1, t=1e-3, sender="agent/dg3", kind="drop")
    assert dec.decode(encode(ev), Event, key=keys.event(RUN, "agent", "dg3")) == ev
    assert dec.decode(encode(ev), Event, key=keys.event(RUN, "agent", "dg2")) is None
    assert dec.rejected["agent/dg2"] == 3


def test_an_output_is_checked_as_its_two_parts_would_be():
    """The combined message of an agent: its own key, sender and DG, and a consensus value
    that is all three numbers or none (a part of one is rejected, never half used)."""
    dec = Decoder(RUN, n_dg=N_DG, ts=1e-3, now=1)
    out = Output(run=RUN, tick=1, t=1e-3, sender="agent/dg2", dg=2, omega_n=314.0, v_n=380.0,
                 e_v=0.5, e_w=-0.25, mp_p=0.125)
    key = keys.output(RUN, 2)
    assert dec.decode(encode(out), Output, key=key) == out
    assert out.setpoint() == Setpoint(run=RUN, tick=1, t=1e-3, sender="agent/dg2", dg=2,
                                      omega_n=314.0, v_n=380.0)
    assert out.consensus() == Consensus(run=RUN, tick=1, t=1e-3, sender="agent/dg2", dg=2,
                                        e_v=0.5, e_w=-0.25, mp_p=0.125)
    bare = msgspec.structs.replace(out, e_v=None, e_w=None, mp_p=None)
    assert dec.decode(encode(bare), Output, key=key) == bare and bare.consensus() is None
    part = msgspec.structs.replace(out, e_w=None)
    assert dec.decode(encode(part), Output, key=key) is None
    assert dec.decode(encode(msgspec.structs.replace(out, sender="agent/dg3")), Output,
                      key=key) is None
    assert dec.decode(encode(out), Output, key=keys.output(RUN, 3)) is None
    assert dec.decode(encode(out).replace(b'"e_v":0.5', b'"e_v":1e300'), Output, key=key) is None
    assert dec.reasons == {"invalid field": 1, "wrong sender": 1, "wrong DG": 1,
                           "out of range": 1}
    assert dec.rejected == {"agent/dg2": 3, "agent/dg3": 1}


def test_rejects_are_counted_per_owner_and_logged_once(caplog):
    dec = Decoder(RUN, n_dg=N_DG)
    with caplog.at_level(logging.WARNING, logger="bus.messages"):
        for _ in range(3):
            dec.decode(_raw(run="x", sender="agent/dg4"), State, key=keys.state(RUN, 2))
        dec.decode(b"garbage", Consensus, key=keys.consensus(RUN, 4))
        dec.decode(b"garbage", LinkCommand, key=keys.link(RUN))  # an operator's: no owner
        dec.decode_key(b"garbage", f"gs/{RUN}/elsewhere")
        dec.decode(b"garbage", State)
    assert dec.rejected == {"plant/main": 3, "agent/dg4": 1, "control/link": 1, "unknown key": 1,
                            "?": 1}
    assert len(caplog.records) == 5


def test_made_up_owners_cannot_grow_the_counters():
    dec = Decoder(RUN, n_dg=N_DG)
    for i in range(1000):
        dec.decode(b"x", Stats, key=keys.stats(RUN, "role", f"id{i}"))
    assert len(dec.rejected) == 65 and dec.rejected["other"] == 1000 - 64


def test_window_follows_what_is_taken_in():
    dec = Decoder(RUN, n_dg=N_DG, ahead=5, behind=5)
    assert dec.decode(encode(_state(tick=1000)), State) is not None  # no `now`: it sets it
    assert dec.now == 1000
    assert dec.decode(encode(_state(tick=1005)), State) is not None
    assert dec.now == 1005  # moved up by what it took in
    assert dec.decode(encode(_state(tick=999)), State) is None
    assert dec.decode(encode(_state(tick=1011)), State) is None
    cmd = LinkCommand(run=RUN, tick=0, t=0.0, sender="link/cli", action="cut", src=1, dst=2)
    assert dec.decode(encode(cmd), LinkCommand) is not None  # a command has its own clock
    with pytest.raises(ValueError, match="message type"):
        dec.decode(b"{}", dict)


def test_link_command_ends_and_values_are_checked():
    dec = Decoder(RUN, n_dg=3)
    cmd = dict(run=RUN, tick=0, t=0.0, sender="cli/link")
    assert dec.decode(encode(LinkCommand(**cmd, action="cut", src=0, dst=3)), LinkCommand)
    every = LinkCommand(**cmd, action="cut", src=keys.ANY, dst=keys.ANY)
    assert dec.decode(encode(every), LinkCommand)
    assert dec.decode(encode(LinkCommand(**cmd, action="cut", src=4, dst=1)), LinkCommand) is None
    for action, value in (("loss", 5.0), ("loss", None), ("delay", -1.0), ("delay", 1e300)):
        bad = LinkCommand(**cmd, action=action, src=1, dst=2, value=value)
        assert dec.decode(encode(bad), LinkCommand) is None
    assert dec.reasons == {"no such DG": 1, "out of range": 4}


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
