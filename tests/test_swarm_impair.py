"""Link impairments in a lockstep swarm run: seeded, reproducible, recorded, counted.

::

    agent 2 --consensus--> [ 30% Bernoulli loss ] --> agent 3     (drops are Events)
    agent 1 --consensus--> [ delay 2 ms = 2 ticks ] --> agent 2   (delays are Events)
    plant  --state-------> [ 5% loss ]             --> agent 5    (the last value is used)

Two runs with the same seed record the same message contents (run id aside); another seed
records others. The run completes, every drop is in the MCAP, and the report's counts are the
file's.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import pytest

from swarm.mcapio import iter_messages, read_summary

pytestmark = pytest.mark.processes

SCENARIO = """
[run]
system = "ring5"
duration = 0.2
warmup = 0.05
initial = "steady"
ts = 1e-3

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0

[[link]]
from = 2
to = 3
loss = 0.3

[[link]]
from = 1
to = 2
delay = 0.002

[[link]]
from = "plant"
to = 5
loss = 0.05
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory, launch):
    """Three runs of the impaired scenario: seeds 1, 1 and 2; yields {name: (folder, report)}."""
    root = tmp_path_factory.mktemp("impair")
    scenario = root / "ring5_lossy.toml"
    scenario.write_text(SCENARIO)
    out = {}
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        folder = root / name
        with launch(scenario, folder, "--seed", str(seed)) as proc:
            stdout, stderr = proc.communicate(timeout=240)
        assert proc.returncode == 0, stderr
        out[name] = (folder, json.loads(stdout.splitlines()[-1]))
    yield out


def test_same_seed_same_messages_other_seed_differs(runs):
    a, b, c = (_contents(*runs[k]) for k in "abc")
    assert a == b
    assert a != c
    assert sum(a.values()) == sum(b.values())


def test_thirty_percent_loss_completes_and_drops_are_recorded(runs):
    folder, report = runs["a"]
    assert report["t_end"] == pytest.approx(0.2)
    drops = [r.msg for r in iter_messages(folder / "run.mcap", kinds=["event"])
             if r.msg.kind == "drop"]
    on_23 = [ev for ev in drops if ev.link == "2->3"]
    assert 0.15 < len(on_23) / 199 < 0.45
    assert {ev.link for ev in drops} == {"2->3", "plant->5"}
    assert all(ev.sender == "agent/dg3" for ev in on_23)


def test_report_counts_match_the_file(runs):
    folder, report = runs["a"]
    links = report["messages"]["links"]
    events = Counter((r.msg.kind, r.msg.link)
                     for r in iter_messages(folder / "run.mcap", kinds=["event"]))
    for link in ("2->3", "plant->5", "1->2"):
        assert links[link]["dropped"] == events["drop", link]
        assert links[link]["delayed"] == events["delay", link]
    assert links["1->2"]["delayed"] == links["1->2"]["received"] > 0
    assert links["2->3"]["delivered"] == links["2->3"]["received"] - links["2->3"]["dropped"]
    assert read_summary(folder / "run.mcap").message_count == report["messages"]["sent_total"]


def _contents(folder: Path, report: dict) -> Counter:
    """Every recorded (key, payload) with the run id blanked out, as a multiset.

    The launcher's closing event carries the run's wall time, the one thing a rerun cannot
    repeat; it is left out.
    """
    run = re.escape(report["run"])
    found: Counter = Counter()
    for rec in iter_messages(folder / "run.mcap", decode=False):
        if b'"sender":"launcher/main"' in rec.data and b'"kind":"end"' in rec.data:
            continue
        key = re.sub(run, "RUN", rec.key)
        found[key, re.sub(run.encode(), b"RUN", rec.data)] += 1
    return found
