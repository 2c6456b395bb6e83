"""Link impairments: reproducible per (seed, link, tick), right rates, exact cuts, live commands.

DG j --[LinkModel j->i: cut? burst? loss? delay?]--> agent i      (plant -> i is source 0)
"""

import itertools
import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus.exceptions import BusError
from bus.impair import (
    Burst,
    DelayRange,
    LinkModel,
    LinkSpec,
    build_links,
    parse_link_specs,
)
from bus.keys import ANY, PLANT, Link
from bus.messages import LinkCommand

TS = 1e-3
RING = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]


def model(seed=1, src=2, dst=3, **kw):
    return LinkModel(src, dst, seed=seed, ts=TS, **kw)


def trace(m, ticks):
    return [m.decide(k) for k in ticks]


def test_same_seed_same_decisions_other_seed_others():
    kw = dict(loss=0.3, delay=DelayRange(0.0, 0.01), burst=Burst(p_gb=0.05, p_bg=0.3))
    a, b, c = model(seed=5, **kw), model(seed=5, **kw), model(seed=6, **kw)
    ticks = range(2000)
    assert trace(a, ticks) == trace(b, ticks)
    assert trace(a, ticks) != trace(c, ticks)
    assert trace(model(seed=5, src=3, dst=2, **kw), ticks) != trace(a, ticks)  # other direction


def test_decisions_do_not_depend_on_call_order_or_repeats():
    kw = dict(loss=0.2, burst=Burst(p_gb=0.02, p_bg=0.2, loss_good=0.01, loss_bad=0.9))
    forward = trace(model(**kw), range(500))
    m = model(**kw)
    shuffled = {k: m.decide(k) for k in [*range(499, 250, -1), *range(0, 251), 7, 7, 300]}
    assert [shuffled[k] for k in range(500)] == forward
    sparse = model(**kw)  # a receiver that misses messages asks only for some ticks
    assert [sparse.decide(k) for k in range(0, 500, 7)] == forward[::7]


@pytest.mark.parametrize("p", [0.05, 0.3, 0.9])
def test_bernoulli_loss_rate(p):
    n = 20_000
    m = model(seed=11, loss=p)
    drops = sum(m.admit(k).drop for k in range(n))
    assert abs(drops / n - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert (m.dropped, m.passed) == (drops, n - drops)
    # consecutive losses are independent: P(drop | previous drop) ~ p
    d = [m.decide(k).drop for k in range(n)]
    pairs = sum(a and b for a, b in itertools.pairwise(d))
    assert abs(pairs / max(1, sum(d[:-1])) - p) < 0.03


def test_gilbert_elliott_bursts():
    burst = Burst(p_gb=0.02, p_bg=0.25)  # mean burst 4 ticks, stationary bad share 0.074
    m = model(seed=3, burst=burst)
    n = 50_000
    d = [m.decide(k).drop for k in range(n)]
    runs, length = [], 0
    for x in d:
        if x:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    rate = sum(d) / n
    pi_bad = burst.p_gb / (burst.p_gb + burst.p_bg)
    assert abs(rate - pi_bad) < 0.015
    assert abs(sum(runs) / len(runs) - 1 / burst.p_bg) < 0.5  # geometric runs, mean 4
    # bursty: far more losses follow a loss than independent loss at the same rate would give
    after = sum(a and b for a, b in itertools.pairwise(d)) / sum(d[:-1])
    assert after > 0.6 > 5 * rate
    assert {dec.reason for dec in trace(m, range(2000)) if dec.drop} == {"burst"}


def test_gilbert_elliott_good_and_bad_state_losses():
    m = model(seed=4, burst=Burst(p_gb=0.0, p_bg=1.0, loss_good=0.1, loss_bad=1.0))
    rate = sum(m.decide(k).drop for k in range(20_000)) / 20_000  # always good
    assert abs(rate - 0.1) < 0.01


@given(on=st.integers(0, 500), length=st.integers(1, 500))
def test_cuts_are_exact_in_ticks(on, length):
    t_on, t_off = on * TS, (on + length) * TS  # e.g. 0.3 = 300 * 0.001 only up to rounding
    m = model(cuts=[(t_on, t_off)])
    dropped = [k for k in range(1200) if m.decide(k).drop]
    assert dropped == list(range(on, on + length))
    assert all(m.decide(k).reason == "cut" for k in dropped)


def test_several_cut_windows_and_no_other_impairment():
    m = model(cuts=[(0.1, 0.2), (0.5, 0.5001)])
    dropped = [k for k in range(1000) if m.decide(k).drop]
    assert dropped == [*range(100, 200), 500]


def test_delays_fixed_and_random():
    fixed = model(delay=0.005)
    assert fixed.decide(3) == fixed.decide(4)
    assert (fixed.decide(3).delay_ticks, fixed.decide(3).delay_s) == (5, 0.005)
    rnd = model(delay=DelayRange(0.002, 0.004))
    ds = [rnd.admit(k) for k in range(5000)]
    assert {d.delay_ticks for d in ds} == {2, 3, 4}
    assert all(0.002 <= d.delay_s <= 0.004 for d in ds)
    assert abs(sum(d.delay_s for d in ds) / len(ds) - 0.003) < 1e-4
    assert rnd.delayed == 5000


def test_no_impairment_passes_everything():
    m = model()
    assert not m.impaired
    assert all(not d.drop and d.delay_ticks == 0 for d in trace(m, range(100)))


def _cmd(action, src, dst, value=None):
    return LinkCommand(
        run="r", tick=0, t=0.0, sender="cli/link", action=action, src=src, dst=dst, value=value
    )


def test_live_commands():
    links = build_links([], RING, n_dg=5, seed=1, ts=TS)
    assert links.apply(_cmd("cut", 2, 3)) == ["2->3"]
    assert links.admit(2, 3, 10).reason == "live cut"
    assert not links.admit(1, 2, 10).drop
    assert links.apply(_cmd("loss", ANY, 3, 1.0)) == ["2->3"]
    assert links.apply(_cmd("restore", 2, 3)) == ["2->3"]
    assert not links.admit(2, 3, 10).drop
    assert sorted(links.apply(_cmd("delay", ANY, ANY, 0.002))) == sorted(
        Link(j, i).name for j, i in RING
    )
    assert links.admit(4, 5, 1).delay_ticks == 2
    assert not links.admit(PLANT, 5, 1).delay_ticks  # every DG leaves the plant paths alone
    assert links.apply(_cmd("loss", PLANT, 1, 1.0)) == ["plant->1"]
    assert links.admit(PLANT, 1, 1).reason == "live loss"
    with pytest.raises(BusError, match="probability"):
        links.apply(_cmd("loss", 1, 2, 1.5))
    assert links.counts()["dropped"] == {"2->3": 1, "plant->1": 1}


def test_build_links_merges_entries_in_order():
    specs = parse_link_specs(
        [
            {"from": "*", "to": "*", "loss": 0.1, "cut": [[0.1, 0.2]]},
            {"from": 2, "to": 3, "loss": 0.5, "delay": {"min": 0.001, "max": 0.002}},
            {"from": "*", "to": 3, "cut": [[0.5, 0.6]]},
            {"from": "plant", "to": 1, "delay": 0.003},
        ]
    )
    links = build_links(specs, RING, n_dg=5, seed=9, ts=TS)
    assert set(links) == {*RING, *((PLANT, i) for i in range(1, 6))}
    assert links[2, 3].loss == 0.5 and links[2, 3].delay == DelayRange(0.001, 0.002)
    assert links[2, 3].cuts == ((0.1, 0.2), (0.5, 0.6))
    assert links[1, 2].loss == 0.1 and links[1, 2].cuts == ((0.1, 0.2),)
    assert links[PLANT, 1].delay == 0.003 and not links[PLANT, 2].impaired
    assert set(links.into(3)) == {(2, 3), (PLANT, 3)}


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"from": 2, "to": 4}, r"link\[0\]: from = 2, to = 4 is no link"),
        ({"from": 7, "to": 1}, r"link\[0\]\.from = 7"),
        ({"from": 1, "to": 2, "loss": 1.5}, r"link\[0\]\.loss"),
        ({"from": 1, "to": 2, "loss": -0.1}, r"link\[0\]\.loss"),
        ({"from": 1, "to": 2, "delay": -1}, r"link\[0\]\.delay"),
        ({"from": 1, "to": 2, "delay": {"min": 2, "max": 1}}, r"link\[0\]\.delay: max"),
        ({"from": 1, "to": 2, "cut": [[0.5, 0.2]]}, r"link\[0\]\.cut\[0\]"),
        ({"from": 1, "to": 2, "burst": {"p_gb": 2, "p_bg": 0.1}}, r"link\[0\]\.burst\.p_gb"),
    ],
)
def test_bad_link_specs_name_the_field(entry, match):
    with pytest.raises(BusError, match=match):
        build_links(parse_link_specs([entry]), RING, n_dg=5, seed=1, ts=TS)


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"form": 1}, "unknown field `form`"),
        ({"from": "x"}, r"\$\.from"),
        ({"from": 1, "to": 2, "loss": "high"}, r"\$\.loss"),
        ({"from": 1, "to": 2, "burst": {"p_gb": 0.1}}, "p_bg"),
        ({"from": 1, "to": 2, "cut": [[1]]}, r"\$\.cut"),
    ],
)
def test_bad_link_tables_are_refused_on_decoding(entry, match):
    with pytest.raises(BusError, match=match):
        parse_link_specs([{}, entry])
    with pytest.raises(BusError, match=r"link\[1\]"):
        parse_link_specs([{}, entry])


def test_link_spec_uses_from_and_to_on_the_wire():
    spec = LinkSpec(src=2, dst=3, loss=0.25)
    assert msgspec.to_builtins(spec) == {"from": 2, "to": 3, "loss": 0.25, "cut": []}


def test_link_names_parse_back():
    for src, dst in [(1, 2), (12, 3), (PLANT, 4), (4, PLANT)]:
        assert Link.parse(Link(src, dst).name) == (src, dst)
    for bad in ["2", "a-b", "2-3-4", "-1-2", "2-0", "", "plant-plant", "3-3"]:
        with pytest.raises(BusError, match="link"):
            Link.parse(bad)
