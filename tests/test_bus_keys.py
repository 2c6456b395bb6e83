"""Key expressions of a run: every builder parses back to what built it; bad parts are refused.

state(run, i) --parse--> Key(run, "state", i)
"""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import keys
from bus.exceptions import BusError

runs = st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}\Z")
dgs = st.integers(min_value=1, max_value=999_999)
roles = st.sampled_from(["agent", "plant", "recorder", "launcher"])

PER_DG = {"state": keys.state, "consensus": keys.consensus, "setpoint": keys.setpoint}
PER_RUN = {
    "clock": keys.clock,
    "control/config": keys.config,
    "control/start": keys.start,
    "control/stop": keys.stop,
    "control/link": keys.link,
}


@given(run=runs, dg=dgs, kind=st.sampled_from(sorted(PER_DG)))
def test_per_dg_keys_round_trip(run, dg, kind):
    assert keys.parse(PER_DG[kind](run, dg)) == keys.Key(run, kind, dg)


@given(run=runs, kind=st.sampled_from(sorted(PER_RUN)))
def test_per_run_keys_round_trip(run, kind):
    assert keys.parse(PER_RUN[kind](run)) == keys.Key(run, kind, None)


@given(run=runs, role=roles, dg=dgs, which=st.sampled_from([keys.alive, keys.stats]))
def test_member_keys_round_trip(run, role, dg, which):
    key = which(run, role, keys.agent_id(dg))
    parsed = keys.parse(key)
    assert parsed.run == run
    assert parsed.kind == which.__name__
    assert parsed.dg == (dg if role == "agent" else None)
    assert keys.member(key) == (role, keys.agent_id(dg))


@given(run=runs, role=roles, dg=dgs)
def test_event_keys_name_their_member(run, role, dg):
    key = keys.event(run, role, keys.agent_id(dg))
    assert keys.parse(key) == keys.Key(run, "event", None)  # an event's dg is what it is about
    assert keys.member(key) == keys.owner(key) == (role, keys.agent_id(dg))


@given(run=runs, dg=dgs)
def test_wildcards_match_their_keys(run, dg):
    import zenoh

    pairs = [
        (keys.state_all(run), keys.state(run, dg)),
        (keys.consensus_all(run), keys.consensus(run, dg)),
        (keys.setpoint_all(run), keys.setpoint(run, dg)),
        (keys.control_all(run), keys.link(run)),
        (keys.alive_all(run, "agent"), keys.alive(run, "agent", keys.agent_id(dg))),
        (keys.all(run), keys.event(run, "agent", keys.agent_id(dg))),
        (keys.event_all(run), keys.event(run, "plant", "main")),
    ]
    for expr, key in pairs:
        assert zenoh.KeyExpr(expr).includes(zenoh.KeyExpr(key))
    assert not zenoh.KeyExpr(keys.state_all(run)).includes(keys.consensus(run, dg))
    assert not zenoh.KeyExpr(keys.all(run)).includes(keys.all(run + "x").rstrip("*/") + "/event")


@pytest.mark.parametrize("run", ["", "a/b", "a*", "$x", "a b", "-lead", "x" * 65, "a#", "é"])
def test_bad_run_ids_are_refused(run):
    with pytest.raises(BusError, match="run id"):
        keys.state(run, 1)


@pytest.mark.parametrize("dg", [0, -1, True, 1.0, "1"])
def test_bad_dg_numbers_are_refused(dg):
    with pytest.raises(BusError, match="DG number"):
        keys.state("r", dg)


@pytest.mark.parametrize(
    "key",
    [
        "gs/r/plant/dg0/state",
        "gs/r/plant/dg01/state",
        "gs/r/plant/dgx/state",
        "gs/r/agent/dg1/state",
        "gs/r/control/other",
        "gs/r/alive/agent",
        "gs/r",
        "xx/r/event",
        "gs/a*/event",
        "gs/r/event/extra",
        "gs/r/event",  # every event is on its member's key
    ],
)
def test_parse_refuses_foreign_keys(key):
    with pytest.raises(BusError, match="not a gridswarm key"):
        keys.parse(key)


@given(text=st.text(max_size=80))
def test_parse_never_fails_other_than_bus_error(text):
    try:
        parsed = keys.parse(text)
    except BusError:
        return
    assert text.startswith("gs/") and parsed.kind in keys.KINDS
