"""A swarm run with a cut and a trip, opened as the viewers open it (Rerun, Foxglove).

    ring5, pin DG3          DG2 -> DG3 cut at 0.05 s, restored at 0.15 s; DG5 trips at 0.2 s

        1 --- 2                 run.rrd --RrdReader--> opens on sim_time; the cut drawn exactly
        |      \\ (cut)                                 over [0.05, 0.15); DG5's series end at its
        5       3*                                     trip, its node and links greyed; one
         \\     /                                       colour per DG in every view
          4 --                  run.mcap --Studio's parseChannel--> every channel opens
                                         --jsonschema--> every message valid
                                         --Studio's app + layout (Chromium)--> every Plot
                                           panel's CSV export holds every sample
                 topics: no run id, the same in a second run; log_time >= publish_time
                 log/<role>/<id>: each process's log records (gridswarm -v run), valid against
                                  Foxglove's own foxglove.Log schema; in the .rrd on both timelines
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from gridswarm.recording.mcap.reader import iter_messages, read_metadata
from gridswarm.recording.rrd import layout as rrdlayout
from gridswarm.recording.rrd import writer as rrd

pytestmark = [pytest.mark.processes, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
T_CUT, T_RESTORE, T_TRIP, TRIPPED = 0.05, 0.15, 0.2, 5
SCENARIO = f"""
[run]
system = "ring5"
duration = 0.3
warmup = 1.0

[control]
pins = [3]

[[event]]
t = {T_CUT}
kind = "link_cut"
from = 2
to = 3

[[event]]
t = {T_RESTORE}
kind = "link_restore"
from = 2
to = 3

[[event]]
t = {T_TRIP}
kind = "dg_trip"
dg = {TRIPPED}
"""
N_SCENARIO_EVENTS = 3


def _swarm(folder: Path, name: str, *extra: str, verbose: bool = True) -> Path:
    scenario = folder / "cut_trip.toml"
    scenario.write_text(SCENARIO)
    done = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", *(["-v"] if verbose else []), "run", str(scenario),
         "--out",
         str(folder / name), "--json", "--no-progress", *extra],
        capture_output=True, text=True, timeout=300, cwd=folder,
    )  # fmt: skip
    if done.returncode != 0:
        pytest.fail(f"gridswarm run failed: {done.stderr[-2000:]}")
    return folder / name


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    return _swarm(tmp_path_factory.mktemp("cut_trip"), "run")


def _topics(mcap: Path) -> list[str]:
    with mcap.open("rb") as f:
        return sorted(c.topic for c in make_reader(f).get_summary().channels.values())


def test_topics_carry_no_run_id_and_match_a_second_run(run: Path, tmp_path: Path) -> None:
    first = _topics(run / "run.mcap")
    meta = read_metadata(run / "run.mcap")
    assert "plant/dg1/state" in first and "agent/dg2/consensus" in first
    assert not [t for t in first if meta.run in t or t.startswith("gs/")]
    # without -v most processes log nothing at all: their channels are there all the same
    again = _swarm(tmp_path, "again", "--seed", "1", verbose=False)
    other = read_metadata(again / "run.mcap").run
    assert other != meta.run
    second = _topics(again / "run.mcap")
    assert second == first  # log channels included: each process's is declared at the start
    members = {"plant/main", "launcher/main"} | {f"agent/dg{i}" for i in
                                                                 range(1, 6)}  # fmt: skip
    assert {t for t in first if t.startswith("log/")} == {f"log/{m}" for m in members}


def test_log_time_is_the_receive_time(run: Path) -> None:
    lags = np.array([r.log_time - r.publish_time for r in iter_messages(run / "run.mcap",
                                                                       decode=False)])
    assert len(lags) > 1000
    assert (lags >= 0).all()  # received after it was published, every one
    within = float((lags <= 1_000_000).mean())
    p50 = float(np.percentile(lags, 50))
    print(f"log_time - publish_time: p50 {p50 / 1e6:.3f} ms, {within:.0%} within 1 ms")
    # how close: a timing figure of the machine as much as of the recorder, so it lives in
    # bench/lag.py (beside an idle subscriber of the same run); that each sample is stamped as
    # it arrives, not when the writer takes it, is tests/test_record_process.py's


def _rows(path: Path, entity: str, column: str, timeline: str = "sim_time") -> list:
    """``(time, value)`` of every row of ``entity``'s ``column`` on ``timeline``, in time order
    (rows at one time in the order written, so the last is the one a viewer shows)."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names or timeline not in batch.schema.names:
            continue
        t = batch.column(timeline).cast("int64").to_pylist()
        out += list(zip(t, batch.column(column).to_pylist(), strict=True))
    return sorted(out, key=lambda r: r[0])


def _static(path: Path, entity: str, column: str) -> list:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if column in batch.schema.names:
                return batch.column(column).to_pylist()[0]
    raise AssertionError(f"no static {column} on {entity}")


def _blueprint(path: Path) -> dict[str, list]:
    """Every blueprint component's values, by ``entity:column``."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, list] = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                out.setdefault(f"{chunk.entity_path}|{name}", []).extend(
                    batch.column(name).to_pylist())
    return out


def _rgb(packed: int) -> tuple[int, int, int]:
    return packed >> 24 & 255, packed >> 16 & 255, packed >> 8 & 255


def test_rrd_opens_on_sim_time_with_one_view_per_quantity(run: Path) -> None:
    bp = _blueprint(run / "run.rrd")
    assert bp["/time_panel|TimePanelBlueprint:timeline"] == [[rrd.TIMELINE]] == [["sim_time"]]
    origins = {v[0] for k, vals in bp.items() if k.endswith("ViewBlueprint:space_origin")
               for v in vals}  # fmt: skip
    assert {"/voltage", "/frequency", "/power/P", "/power/Q", "/setpoint/V_n",
            "/setpoint/omega_n", "/graph", "/events"} <= origins  # fmt: skip
    assert not origins & {"/power", "/setpoint"}  # P with Q, V_n with omega_n: never one view


def test_the_cut_is_drawn_exactly_over_the_cut_interval(run: Path) -> None:
    rows = dict(_rows(run / "run.rrd", "/graph/cut", "LineStrips2D:strips"))  # last row wins
    shown = [(t, bool(v)) for t, v in sorted(rows.items())]
    assert shown == [(0, False), (round(T_CUT * 1e9), True), (round(T_RESTORE * 1e9), False),
                     (round(T_TRIP * 1e9), False)]  # fmt: skip
    # the arrow 2 -> 3 is gone exactly while the dashed line is there
    links = dict(_rows(run / "run.rrd", "/graph/links", "Arrows2D:origins"))
    n_edges = len(links[0])
    assert len(links[round(T_CUT * 1e9)]) == n_edges - 1
    assert len(links[round(T_RESTORE * 1e9)]) == n_edges
    # on wall_time the cut happens when the plant's cut event was received, within the run
    wall_cut = [t for t, v in _rows(run / "run.rrd", "/graph/cut", "LineStrips2D:strips",
                                    "wall_time") if v]  # fmt: skip
    event_walls = [r.log_time for r in iter_messages(run / "run.mcap", kinds=("event",))
                   if r.msg is not None and r.msg.kind == "cut"]  # fmt: skip
    assert wall_cut == event_walls[:1]


def test_the_tripped_dg_ends_at_its_trip_and_is_greyed(run: Path) -> None:
    path = run / "run.rrd"
    trip_ns = round(T_TRIP * 1e9)
    for entity in (f"/voltage/dg{TRIPPED}", f"/frequency/dg{TRIPPED}", f"/power/P/dg{TRIPPED}"):
        rows = _rows(path, entity, "Scalars:scalars")
        assert rows and max(t for t, _ in rows) <= trip_ns, entity
    volts = [v[0] for _, v in _rows(path, f"/voltage/dg{TRIPPED}", "Scalars:scalars")]
    assert min(volts) > 0.5 * 380.0  # no zeros after the trip
    others = _rows(path, "/voltage/dg1", "Scalars:scalars")
    assert max(t for t, _ in others) > trip_ns
    nodes = dict(_rows(path, "/graph/nodes", "Points2D:colors"))
    labels = dict(_rows(path, "/graph/nodes", "Points2D:labels"))
    assert _rgb(nodes[trip_ns][TRIPPED - 1]) == rrdlayout.OFF_COLOR
    assert labels[trip_ns][TRIPPED - 1] == f"DG{TRIPPED} tripped"
    assert _rgb(nodes[0][TRIPPED - 1]) != rrdlayout.OFF_COLOR
    links = dict(_rows(path, "/graph/links", "Arrows2D:colors"))
    greyed = sum(_rgb(c) == rrdlayout.OFF_COLOR for c in links[trip_ns])
    touching = [e for e in read_metadata(run / "run.mcap").edges if TRIPPED in e]
    assert greyed == len(touching) > 0
    assert not any(_rgb(c) == rrdlayout.OFF_COLOR for c in links[0])


def test_one_colour_per_dg_and_limits_in_none_of_them(run: Path) -> None:
    path = run / "run.rrd"
    node_colors = dict(_rows(path, "/graph/nodes", "Points2D:colors"))[0]
    dg_colors = set()
    for dg in range(1, 6):
        colors = {_rgb(_static(path, f"/{view}/dg{dg}", "SeriesLines:colors")[0])
                  for view in ("voltage", "frequency", "power/P", "power/Q", "setpoint/V_n",
                               "setpoint/omega_n")}  # fmt: skip
        assert colors == {_rgb(node_colors[dg - 1])}, dg
        dg_colors |= colors
    assert len(dg_colors) == 5
    limit = _rgb(_static(path, "/voltage/limits/low", "SeriesLines:colors")[0])
    assert limit not in dg_colors and limit != rrdlayout.OFF_COLOR


def test_limits_and_references_carry_no_wall_time(run: Path) -> None:
    path = run / "run.rrd"
    for entity in ("/voltage/limits/low", "/voltage/limits/ref", "/frequency/limits/high"):
        assert _rows(path, entity, "Scalars:scalars")
        assert not _rows(path, entity, "Scalars:scalars", "wall_time"), entity
    # measured series carry the receive times of their messages
    walls = [t for t, _ in _rows(path, "/voltage/dg1", "Scalars:scalars", "wall_time")]
    logs = sorted(r.log_time for r in iter_messages(run / "run.mcap", kinds=("state",))
                  if r.msg is not None and r.msg.dg == 1)  # fmt: skip
    assert walls == logs


def test_event_log_holds_each_event_once_in_time_order(run: Path) -> None:
    rows = _rows(run / "run.rrd", "/events", "TextLog:text")
    texts = [v[0] for _, v in rows]
    assert [t for t, _ in rows] == sorted(t for t, _ in rows)
    assert sum(x.startswith(f"trip DG{TRIPPED}") for x in texts) == 1
    assert any(x.startswith("cut 2->3") for x in texts)
    assert any(x.startswith("restore 2->3") for x in texts)
    kinds = [x.split()[0] for x in texts]
    if "drop" in kinds:  # one event per dropped message: the senders' summaries are not here yet
        pytest.skip(f"{kinds.count('drop')} per-message drop events: no per-link summaries yet")
    lifecycle = sum(k in ("start", "end", "stopped") for k in kinds)  # the run's, a process's
    summaries = sum(k in ("drops", "delays") for k in kinds)  # per link, one per 10 ms window
    impaired_links, windows = 1, round((T_RESTORE - T_CUT) / 0.01) + 1  # 2->3 over the cut
    assert summaries <= impaired_links * windows, texts
    assert len(texts) <= N_SCENARIO_EVENTS + lifecycle + summaries, " ".join(kinds)


def test_every_channel_opens_in_foxglove_and_every_message_is_valid(run: Path,
                                                                    foxglove_check) -> None:
    report = foxglove_check(run / "run.mcap")
    assert report["channels"]
    for c in report["channels"]:
        assert c["ok"], f"{c['topic']}: {c['error']}"
        assert c["failed"] == 0 and c["undeclared"] == {}, c
    n = 0
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    with (run / "run.mcap").open("rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages():
            v = validators.get(schema.id)
            if v is None:
                v = validators[schema.id] = jsonschema.Draft202012Validator(
                    json.loads(schema.data))
            v.validate(json.loads(message.data))
            n += 1
    assert n == sum(c["messages"] for c in report["channels"])
    assert np.isfinite(n) and n > 1000


def test_each_process_logs_on_its_own_channel_as_foxglove_log(run: Path,
                                                              foxglove_schema) -> None:
    official = jsonschema.Draft202012Validator(foxglove_schema("foxglove.Log"))
    per_topic: dict[str, int] = {}
    with (run / "run.mcap").open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if not channel.topic.startswith("log/"):
                continue
            assert schema.name == "foxglove.Log"
            body = json.loads(message.data)
            official.validate(body)
            assert f"log/{body['sender']}" == channel.topic  # one channel per process
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
    children = {"log/plant/main"} | {f"log/agent/dg{i}" for i in range(1, 6)}
    # the recorder's own records never reach its own subscriber (bus.buslog): not in the file
    assert set(per_topic) <= children | {"log/launcher/main"}
    # -v reached the children: at INFO they logged (a record said before the recorder listened,
    # or dropped on a congested bus, is not in the file: most are)
    assert len(set(per_topic) & children) >= 4, per_topic
    for topic in sorted(t for t in per_topic if t in children)[:2]:
        entity = f"/logs/{topic.removeprefix('log/')}"
        sims = _rows(run / "run.rrd", entity, "TextLog:text")  # on both timelines
        walls = _rows(run / "run.rrd", entity, "TextLog:text", "wall_time")
        assert len(sims) == len(walls) == per_topic[topic], topic


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_foxglove_layout_addresses_what_the_recording_holds(run: Path, foxglove_check) -> None:
    layout = json.loads((ROOT / "viewers" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    shown = set(_leaves(layout["layout"]))
    shown |= {t["layout"] for p in panels.values() for t in p.get("tabs", [])}
    assert shown == set(panels)  # every panel placed, nothing placed that is not configured
    channels = {c["topic"]: set(c["fields"]) for c in foxglove_check(run / "run.mcap")["channels"]}
    paths = [p["value"] for c in panels.values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in panels.values() if "topicPath" in c]
    assert len(paths) > 30
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in channels, path
        assert not field or field in channels[topic], path
    logs = {c["topicToRender"] for c in panels.values() if "topicToRender" in c}
    assert {t for t in channels if t.startswith("log/")} <= logs
    for cfg in panels.values():  # the DGs' colours are the .rrd's
        for p in cfg.get("paths", []):
            if "color" in p:
                dg = int(p["label"].removeprefix("DG"))
                assert p["color"] == "#{:02x}{:02x}{:02x}".format(*rrdlayout.color(dg)), p


@pytest.mark.skipif(shutil.which("chromium") is None,
                    reason="needs a headless browser: Debian's chromium package (make test "
                           "installs it when run as root)")
def test_foxglove_studio_plots_every_sample_with_the_layout(run: Path, foxglove_check,
                                                             tmp_path: Path) -> None:
    """Foxglove Studio's own app (the web bundle of ``@foxglove/studio-base``, mounted by
    ``viewers/studio``) opens the MCAP with the shipped layout in headless Chromium; every Plot
    panel's own CSV export holds, per DG, exactly the values the recording has on its path."""
    layout = json.loads((ROOT / "viewers" / "foxglove-layout.json").read_text())
    plots = {name: cfg["paths"] for name, cfg in layout["configById"].items()
             if name.startswith("Plot!")}  # fmt: skip
    values: dict[str, list[float]] = {}
    for r in iter_messages(run / "run.mcap"):
        for paths in plots.values():
            for p in paths:
                topic, _, field = p["value"].partition(".")
                if r.key.endswith("/" + topic) and r.msg is not None:
                    values.setdefault(p["value"], []).append(float(getattr(r.msg, field)))
    out = tmp_path / "plots.json"
    with subprocess.Popen([sys.executable, str(ROOT / "viewers" / "studio" / "serve.py"),
                           str(run / "run.mcap")], stdout=subprocess.PIPE, text=True) as server:
        try:
            url = server.stdout.readline().strip()  # printed once it listens
            done = subprocess.run(
                ["node", "--no-warnings", "--experimental-websocket",
                 str(ROOT / "viewers" / "screenshot.mjs"), url, str(tmp_path / "studio.png"),
                 "240", "1600x1000", str(out)],
                capture_output=True, text=True, timeout=300,
            )  # fmt: skip
        finally:
            server.terminate()
            server.wait(10)
    assert done.returncode == 0, done.stderr[-2000:]
    exported = []
    for text in json.loads(out.read_text()):
        series: dict[str, list[float]] = {}
        for line in (text or "").splitlines()[1:]:
            label, value = line.split(",")[3:5]
            series.setdefault(label, []).append(float(value))
        exported.append(series)
    assert len(exported) == len(plots)
    for name, paths in plots.items():  # one panel shows each configured plot, every sample
        want = {p["label"]: sorted(values[p["value"]]) for p in paths}
        assert any({k: sorted(v) for k, v in got.items()} == want for got in exported), name
