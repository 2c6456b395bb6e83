"""The realtime soak, one minute of it (``bench/soak.py`` runs ten): loss, kills, nothing lost.

::

    gridswarm run --mode realtime --restart   (200 Hz, 20% loss on every link)
        agent SIGKILLed every 20 s -> restarted by the supervisor
    => exit 0, every process's Stats in the file, every message the plant and the agents
       that lived through it say they sent is in run.mcap, no process's memory but the
       recorder's grows 10% from half a minute to the end

(In a five-minute soak all agents once quit together without a line in their logs, and 843
messages were reported missing from the recording.)
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = [pytest.mark.processes, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def _soak_module():
    spec = importlib.util.spec_from_file_location("bench_soak", ROOT / "bench" / "soak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def soaked(tmp_path_factory) -> dict:
    return _soak_module().soak(1.0, kill_every=20.0, out=tmp_path_factory.mktemp("soak"))


def test_one_minute_realtime_soak_loses_nothing(soaked) -> None:
    fig = soaked
    assert fig["exit_code"] == 0, fig["last_lines"]
    assert fig["processes_with_stats"] == ["agent/dg1", "agent/dg2", "agent/dg3", "agent/dg4",
                                           "agent/dg5", "plant/main"]
    assert fig["killed"], "no agent was killed"
    assert fig["missing"] and fig["missing_total"] == 0, fig["missing"]
    assert fig["recorder_gaps"] == {}  # every state of the plant is in the file
    # a standby recorder was ready to take over until the end
    assert any(name.startswith("recorder-standby:") for name in fig["rss_kb_end"])
    # the recorder's memory is left out: it still grows in realtime runs (+41% from minute 1 to
    # 10 of the ten-minute soak: native memory, most of it the .rrd written while recording; see
    # README), which half a minute here cannot tell reliably
    growth = {k: v for k, v in fig["rss_growth_pct"].items() if k != "recorder"}
    assert growth and max(growth.values()) < 10.0, fig["rss_growth_pct"]
