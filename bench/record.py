"""Recorder throughput: MCAP + .rrd through the real recorder process vs the plain mcap writer.

Run as ``.venv/bin/python bench/record.py [--dgs 100] [--ticks 300]``. One run measures, on the
same messages (a synthetic lockstep run of N DGs: per tick a clock, N states, N consensus and N
set points, about 3N messages per tick):

1. baseline: the plain ``mcap`` writer (zstd, 1 MiB chunks) writing the pre-encoded payloads in
   this process;
2. ``McapRecording`` in this process (channel per key, schemas, validation, periodic flushes);
3. the recorder process end to end: a router, a publisher session in this process sending as fast
   as ``CongestionControl.BLOCK`` lets it, the recorder writing ``run.mcap``; rate over the span
   of receive times; loss = sent - recorded;
4. the recorder's CPU cost per message (its CPU seconds minus those of an idle recorder run);
5. the recorder writing ``run.rrd`` at its end, from its finished MCAP;
6. recorder MCAP + .rrd together: messages / (recording span + .rrd time);
7. for reference, rebuilding the ``.rrd`` from the MCAP alone (``replay --to-rrd``).
8. the receive lag ``log_time - publish_time`` (the recorder reads the clock as each sample
   leaves its subscriber's queue) of the flat-out run and of a run paced at
   :data:`PACED_RATE` messages per second: p50, p99 and the share within 1 ms.

Ratios are against the baseline. The 100-DG swarm at 1 kHz would send about 300k messages/s.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bus import keys
from bus import messages as bm
from bus.router import RouterProcess
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.mcap.writer import McapRecording
from gridswarm.recording.replay import to_rrd
from gridswarm.recording.synthetic import RecorderProcess, synthetic_messages, synthetic_metadata

SWARM_RATE = 300_000
PACED_N, PACED_RATE = 4000, 2000.0
"""The paced run: this many messages at this rate (msg/s), for the receive lag of a quiet bus."""
"""Messages per second of a 100-DG swarm at 1 kHz."""


def plain(path: Path, msgs: list[tuple[str, bytes]]) -> float:
    from mcap.writer import CompressionType, Writer

    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("gridswarm.State", "jsonschema", bm.schema_json(bm.State))
        channels: dict[str, int] = {}
        for k, (key, data) in enumerate(msgs):
            cid = channels.get(key)
            if cid is None:
                cid = channels[key] = w.register_channel(key, "json", sid)
            w.add_message(cid, k, data, k)
        w.finish()
    return time.perf_counter() - t0


def ours(path: Path, msgs: list[tuple[str, bytes]], run: str, n_dg: int) -> float:
    t0 = time.perf_counter()
    with McapRecording(path, synthetic_metadata(run, n_dg)) as rec:
        for k, (key, data) in enumerate(msgs):
            rec.write(key, data, log_time=k, publish_time=k)
    return time.perf_counter() - t0


def _cpu_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def recorder(folder: Path, router: str, run: str, msgs: list[tuple[str, bytes]],
             rate: float = 0.0) -> dict:
    """Publish ``msgs`` through the router to a recorder process; return its numbers.

    ``rate`` > 0 paces the publisher at that many messages per second (else as fast as it can).
    """
    with open_session(router, mode="peer") as session:
        cpu0 = _cpu_children()
        args = ["--config-timeout-s", "0", "--linger-s", "2", "--mode", "peer"]
        with RecorderProcess(session, run, router, folder, args) as rec:
            pubs = {}
            t0 = time.perf_counter()
            try:
                for i, (key, data) in enumerate(msgs):
                    pub = pubs.get(key)
                    if pub is None:
                        pub = pubs[key] = publisher(session, key)
                    if rate > 0:
                        ahead = t0 + i / rate - time.perf_counter()
                        if ahead > 0:
                            time.sleep(ahead)
                    pub.put(data)
            finally:
                for pub in pubs.values():
                    pub.undeclare()
            pub_s = time.perf_counter() - t0
            with publisher(session, keys.stop(run)) as stop:
                stop.put(bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="launcher/main",
                                              action="stop")))  # fmt: skip
            code, out, err = rec.wait(600)
        cpu = _cpu_children() - cpu0
    if code != 0:
        raise SystemExit(f"recorder failed: {err}")
    summary = read_summary(folder / "run.mcap")
    rec_meta = summary.recorder
    lags = np.array([r.log_time - r.publish_time
                     for r in iter_messages(folder / "run.mcap", decode=False)], dtype=float)
    span = (int(rec_meta["last_log_ns"]) - int(rec_meta["first_log_ns"])) / 1e9
    return {
        "sent": len(msgs),
        "recorded": summary.message_count - 1,  # the stop command
        "span_s": span,
        "publish_s": pub_s,
        "cpu_s": cpu,
        "max_lag_s": float(rec_meta.get("max_lag_s", 0.0)),
        "rrd_s": json.loads(out.strip().splitlines()[-1])["rrd_s"],
        "lag_p50_us": float(np.percentile(lags, 50) / 1e3) if len(lags) else 0.0,
        "lag_p99_us": float(np.percentile(lags, 99) / 1e3) if len(lags) else 0.0,
        "within_1ms": float((lags <= 1e6).mean()) if len(lags) else 0.0,
        "negative": int((lags < 0).sum()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dgs", type=int, default=100, help="number of DGs (default 100)")
    parser.add_argument("--ticks", type=int, default=300, help="ticks (default 300)")
    args = parser.parse_args()
    run = "bench"
    msgs = [(k, bm.encode(m)) for k, m in synthetic_messages(run, n_dg=args.dgs,
                                                              n_ticks=args.ticks)]  # fmt: skip
    n = len(msgs)
    with tempfile.TemporaryDirectory() as tmp, RouterProcess() as router:
        folder = Path(tmp)
        t_plain = plain(folder / "plain.mcap", msgs)
        t_ours = ours(folder / "ours.mcap", msgs, run, args.dgs)
        idle = recorder(folder / "idle", router.locator, "idle", [])
        full = recorder(folder / "full", router.locator, run, msgs)
        paced = recorder(folder / "paced", router.locator, "paced", [
            (k.replace("gs/bench/", "gs/paced/"), d) for k, d in msgs[:PACED_N]], PACED_RATE)
        t0 = time.perf_counter()
        to_rrd(folder / "full" / "run.mcap", folder / "again.rrd")
        t_convert = time.perf_counter() - t0
        t_rrd = full["rrd_s"]
    base = n / t_plain
    cpu_per_msg = max(full["cpu_s"] - idle["cpu_s"], 1e-9) / n
    rows = [
        ("plain mcap.Writer, in process (baseline)", n, t_plain),
        ("McapRecording, in process", n, t_ours),
        ("recorder process, end to end (receive span)", full["recorded"], full["span_s"]),
        ("recorder process, CPU per message (1 core)", n, cpu_per_msg * n),
        ("recorder's .rrd at the end (from memory)", n, t_rrd),
        ("recorder MCAP + .rrd together", full["recorded"], full["span_s"] + t_rrd),
        (".rrd rebuilt from the MCAP (replay --to-rrd)", n, t_convert),
    ]
    print(f"bench/record.py: {args.dgs} DGs x {args.ticks + 1} ticks = {n} messages "
          f"({sum(len(d) for _, d in msgs) / n:.0f} B each)")  # fmt: skip
    print(f"{'what':<46} {'messages':>9} {'seconds':>8} {'msg/s':>9} {'ratio':>6}")
    for label, count, secs in rows:
        rate = count / secs if secs > 0 else float("inf")
        print(f"{label:<46} {count:>9} {secs:>8.3f} {rate:>9.0f} {rate / base:>6.2f}")
    lost = full["sent"] - full["recorded"]
    together = full["recorded"] / (full["span_s"] + t_rrd)
    print(f"publisher: {full['sent']} sent in {full['publish_s']:.3f} s "
          f"({full['sent'] / full['publish_s']:.0f} msg/s); lost {lost}; "
          f"largest lag {full['max_lag_s']:.3f} s")  # fmt: skip
    print(f"100-DG swarm at 1 kHz needs ~{SWARM_RATE} msg/s: the recorder sustains "
          f"{full['recorded'] / full['span_s']:.0f} msg/s end to end "
          f"({full['recorded'] / full['span_s'] / SWARM_RATE:.2f} of it), "
          f"{1 / cpu_per_msg:.0f} msg/s by its CPU cost")  # fmt: skip
    verdict = "ok" if together / base >= 0.3 and lost == 0 else "BELOW TARGET"
    print(f"target: MCAP + .rrd >= 0.3 of plain, zero loss -> "
          f"{together / base:.2f}, lost {lost}: {verdict}")  # fmt: skip
    print("receive lag log_time - publish_time (read as each sample leaves the queue; "
          "bench/lag.py: against an idle subscriber):")  # fmt: skip
    for label, r in ((f"paced at {PACED_RATE:.0f} msg/s", paced), ("flat out (above)", full)):
        print(f"  {label:<24} p50 {r['lag_p50_us']:9.1f} us  p99 {r['lag_p99_us']:10.1f} us  "
              f"within 1 ms {r['within_1ms']:6.1%}  before publish {r['negative']}")
    print(json.dumps({"plain_rate": base, "together_rate": together, "lost": lost,
                      "paced_within_1ms": paced["within_1ms"],
                      "paced_lag_p50_us": paced["lag_p50_us"],
                      "paced_lag_p99_us": paced["lag_p99_us"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
