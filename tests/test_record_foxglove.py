"""Recordings as Foxglove (and Lichtblick) open them: Studio's own parser on every channel.

    one message of every type --McapRecording--> run.mcap
        run.mcap --check.mjs (Studio's parseChannel + parseJsonSchema)--> every channel opens,
                                                           every field of every message declared
        run.mcap --jsonschema--> every message valid against its channel's schema
"""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from gridswarm.recording.mcap.writer import McapRecording, RunMetadata

RUN = "fox-1"
HEAD = {"run": RUN, "tick": 4, "t": 0.002}


def _every_type() -> list[tuple[str, bm.Message]]:
    agent, plant = "agent/dg2", "plant/main"
    return [
        (keys.state(RUN, 2), bm.State(**HEAD, sender=plant, dg=2, v_od=380.1, v_oq=-0.2,
                                      omega=314.1, p=1e4, q=-3e2, i_od=9.0, i_oq=0.5,
                                      tripped=True)),
        (keys.consensus(RUN, 2), bm.Consensus(**HEAD, sender=agent, dg=2, e_v=0.5, e_w=-0.1,
                                              mp_p=0.9)),
        (keys.setpoint(RUN, 2), bm.Setpoint(**HEAD, sender=agent, dg=2, omega_n=314.5,
                                            v_n=381.0)),
        (keys.clock(RUN), bm.Clock(**HEAD, sender=plant, phase="end")),
        (keys.event(RUN, "plant", "main"), bm.Event(**HEAD, sender=plant, kind="cut",
                                                    link="2->3")),
        (keys.event(RUN, "agent", "dg2"), bm.Event(**HEAD, sender=agent, kind="trip", dg=2,
                                                   value=0.5, text="relay")),
        (keys.event(RUN, "plant", "main"), bm.Event(**HEAD, sender=plant, kind="end")),
        (keys.link(RUN), bm.LinkCommand(**HEAD, sender="link/cli", action="loss", src=keys.ANY,
                                        dst=3, value=0.3)),
        (keys.link(RUN), bm.LinkCommand(**HEAD, sender="link/cli", action="cut", src=0, dst=3)),
        (keys.stop(RUN), bm.Control(**HEAD, sender="launcher/main", action="stop", text="SIGINT")),
        (keys.stats(RUN, "agent", "dg2"), bm.Stats(**HEAD, sender=agent, role="agent", id="dg2",
                                                   sent={"setpoint": 4}, dropped={"1->2": 2},
                                                   missed=1)),
        (keys.log(RUN, "agent", "dg2"), bm.Log(**HEAD, sender=agent,
                                               timestamp=bm.LogTime(sec=1_800_000_000, nsec=5),
                                               level=3, message="late", name="agents.process",
                                               file="process.py", line=7)),
    ]  # fmt: skip


@pytest.fixture
def every_type(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    with McapRecording(path, RunMetadata(run=RUN, n_dg=3)) as rec:
        for i, (key, msg) in enumerate(_every_type()):
            rec.write(key, bm.encode(msg), log_time=i, publish_time=i)
    return path


def test_every_channel_opens_in_foxglove(every_type: Path, foxglove_check) -> None:
    report = foxglove_check(every_type)
    channels = {c["topic"]: c for c in report["channels"]}
    assert len(channels) == len({k for k, _ in _every_type()})
    for topic, c in channels.items():
        assert c["ok"], f"{topic}: {c['error']}"
        assert c["failed"] == 0 and c["undeclared"] == {}, (topic, c)
        tp = bm.type_for_key(keys.topic_key(RUN, topic))
        assert set(c["fields"]) == set(bm.schema(tp)["properties"]), topic


def test_every_message_is_valid_against_its_channel_schema(every_type: Path) -> None:
    n = 0
    with every_type.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            body = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(body)
            jsonschema.validate(json.loads(message.data), body,
                                cls=jsonschema.Draft202012Validator)  # fmt: skip
            tp = bm.type_for_key(keys.topic_key(RUN, channel.topic))
            assert schema.name == bm.schema_name(tp)
            n += 1
    assert n == len(_every_type())


def test_the_check_refuses_a_schema_foxglove_drops(tmp_path: Path, foxglove_check) -> None:
    """The form every channel had before: an untyped enum and an ``anyOf`` with null."""
    from mcap.writer import Writer

    path = tmp_path / "old.mcap"
    old = {"type": "object", "properties": {"type": {"enum": ["Event"]},
                                            "dg": {"anyOf": [{"type": "integer"},
                                                             {"type": "null"}]}}}  # fmt: skip
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("gridswarm.Event", "jsonschema", json.dumps(old).encode())
        cid = w.register_channel("event", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b'{"type":"Event","dg":null}')
        w.finish()
    (channel,) = foxglove_check(path)["channels"]
    assert not channel["ok"]
    assert "Unsupported type" in channel["error"]


def test_optional_fields_are_left_out_not_null() -> None:
    ev = bm.Event(**HEAD, sender="plant/main", kind="end")
    assert json.loads(bm.encode(ev)).keys() == {"type", "run", "tick", "t", "sender", "kind"}
    assert Decoder(RUN).decode(bm.encode(ev), bm.Event) == ev
    for tp in bm.TYPES.values():
        for name, prop in bm.schema(tp)["properties"].items():
            assert isinstance(prop.get("type"), str), (tp.__name__, name)
