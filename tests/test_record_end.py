"""A process that ends while the recorder lags behind loses nothing: it waits for its Stats.

::

    member session --32 000 messages, then its Stats--> recorder (--capacity 256: it lags)
        wait_recorded(): until the recorder declares gs/<run>/recorded/plant/main
        then the member closes its session
    => every message the member sent is in run.mcap, its Stats included

The recorder used to decide that a member's Stats would not come from the clock: the member's
token gone, then 2 s of grace, then a queue quiet for 0.2 s. A recorder starved of CPU (it runs
niced, and the machine is shared) can see its queue quiet while the Stats still waits in its
subscriber, which is the likely way a 60 s soak lost the plant's final Stats; the run was not
reproduced. Now a member holds its token until the recorder confirms its Stats, and the
recorder does not finish while a member's token is there.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.liveliness import wait_alive, wait_recorded
from bus.router import RouterProcess
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

pytestmark = [pytest.mark.processes, pytest.mark.slow]


@pytest.fixture(scope="module")
def bus():
    with RouterProcess() as router, open_session(router.locator, mode="client") as session:
        yield router.locator, session


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_a_member_that_waits_for_its_stats_loses_nothing(bus, tmp_path: Path, mode) -> None:
    locator, session = bus
    run = f"end-{mode}"
    args = ["--config-timeout-s", "0", "--linger-s", "5", "--no-rrd", "--capacity", "256",
            "--mode", mode]
    plant = keys.Member("plant", "main")
    with RecorderProcess(session, run, locator, tmp_path, args) as rec:
        with open_session(locator, mode=mode) as member:
            # as in a run: a process starts once it sees the recorder (subscribed before that)
            wait_alive(member, keys.alive_all(run, "recorder"),
                       [keys.alive(run, "recorder", "main")], 30.0)  # fmt: skip
            sent = publish_all(member, synthetic_messages(run, n_dg=5, n_ticks=2000))
            with publisher(member, keys.stats(run, plant.role, plant.id)) as pub:
                pub.put(bm.encode(bm.Stats(run=run, tick=2000, t=2.0, sender=str(plant),
                                           role=plant.role, id=plant.id)))  # fmt: skip
            said = wait_recorded(member, run, plant, timeout=120.0)
        with publisher(session, keys.stop(run)) as pub:
            pub.put(bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="launcher/main",
                                         action="stop", text="test")))  # fmt: skip
        code, stdout, stderr = rec.wait(timeout=300)
    assert code == 0, stderr
    assert said == "recorded"
    theirs = [r for r in iter_messages(tmp_path / "run.mcap")
              if not r.key.startswith((keys.stop(run), f"gs/{run}/event/recorder/"))]  # fmt: skip
    assert len(theirs) == sent + 1  # every message, and the Stats
    assert any(isinstance(r.msg, bm.Stats) for r in theirs)
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["stats_missing"] == []
    assert json.loads(read_summary(tmp_path / "run.mcap").recorder["stats_missing"]) == []


def test_without_a_recorder_a_member_does_not_wait(bus) -> None:
    locator, _ = bus
    with open_session(locator, mode="client") as member:
        assert wait_recorded(member, "nobody", keys.Member("plant", "main"),
                             timeout=60.0) == "no recorder"  # fmt: skip
