"""The realtime soak, one minute of it (``bench/soak.py`` runs ten): loss, kills, nothing lost.

::

    gridswarm run --mode realtime --restart   (200 Hz, 20% loss on every link)
        agent SIGKILLed every 20 s -> restarted by the supervisor
    => exit 0, every process's Stats in the file, every message the plant and the agents
       that lived through it say they sent is in run.mcap, no process's memory grows 10%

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


def test_one_minute_realtime_soak(tmp_path) -> None:
    fig = _soak_module().soak(1.0, kill_every=20.0, out=tmp_path)
    assert fig["exit_code"] == 0, fig["last_lines"]
    assert fig["processes_with_stats"] == ["agent/dg1", "agent/dg2", "agent/dg3", "agent/dg4",
                                           "agent/dg5", "plant/main"]
    assert fig["killed"], "no agent was killed"
    assert fig["missing"] and fig["missing_total"] == 0, fig["missing"]
    assert fig["recorder_gaps"] == {}  # every state of the plant is in the file
    assert fig["rss_growth_pct"] and max(fig["rss_growth_pct"].values()) < 10.0, fig
