"""Golden values of our own model: ``gridswarm simulate`` of every shipped scenario, pinned.

::

    scenarios/*.toml --simulate--> Trajectory --build_report--> report
                                                                  |  the keys in GOLDEN_KEYS
    tests/golden/simulate_reports.json  <------ equal at rel 1e-9 -+

The plant and the control law are deterministic, so any change to the numbers a scenario
produces is either a bug or a change of the model: this test makes it visible. When the model
changes on purpose, regenerate the file and commit it with the change that explains it::

    .venv/bin/python tests/test_simulate_golden.py          # rewrites tests/golden/*.json

(add ``--check`` to only compare). Only the scalar figures of merit and the per-DG final values
are pinned; run ids, paths and wall-clock times are not, and figures added to the report after
the file was written are not compared until it is regenerated. How these values compare with the
figures printed in the paper is a separate matter, kept in ``tests/test_paper_figures.py``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
GOLDEN = Path(__file__).resolve().parent / "golden" / "simulate_reports.json"

GOLDEN_KEYS = ("pins", "t_end", "t_settle_v", "t_settle_f", "rate_v", "rate_f",
               "sharing_error", "dg", "relay_violations")  # fmt: skip
"""Report keys that are pinned (the others are run ids, paths, wall times or added later)."""

REL = 1e-9
"""Relative tolerance of every float; ``ABS`` is the floor for values that are (near) zero."""
ABS = 1e-12


def golden_report(scenario: Path) -> dict:
    """The pinned part of ``gridswarm simulate``'s report of one scenario file."""
    from swarm.report import build_report
    from swarm.scenario import load_scenario
    from swarm.simulate import simulate

    exp = load_scenario(scenario)
    result = simulate(exp)
    report = build_report(result.traj, run="golden", scenario=scenario.name, pins=exp.pins,
                          wall_s=result.wall_s)  # fmt: skip
    return {key: report[key] for key in GOLDEN_KEYS}


def flatten(value: object, path: str = "") -> dict[str, object]:
    """``{"a": {"b": [1, 2]}}`` -> ``{"a.b.len": 2, "a.b.0": 1, "a.b.1": 2}`` (leaves keep their
    types; a list's length is a leaf too, so an entry more or less is a difference).

    >>> flatten({"a": {"b": [1, None]}, "c": "x", "d": []})
    {'a.b.len': 2, 'a.b.0': 1, 'a.b.1': None, 'c': 'x', 'd.len': 0}
    """
    flat: dict[str, object] = {}
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = ((str(i), v) for i, v in enumerate(value))
        flat[f"{path}.len" if path else "len"] = len(value)
    else:
        return {path: value}
    for key, item in items:
        flat.update(flatten(item, f"{path}.{key}" if path else str(key)))
    return flat


def differences(got: dict, want: dict) -> list[str]:
    """Every leaf of ``want`` that ``got`` lacks or holds otherwise (floats beyond REL/ABS,
    others at all). Leaves only ``got`` has are figures added since: not compared.

    >>> differences({"x": 1.0 + 1e-12, "n": [1], "new": 2}, {"x": 1.0, "n": [1]})
    []
    >>> differences({"x": 1.1, "y": None}, {"x": 1.0, "y": 0.5, "z": 1})
    ['x: 1.1 != 1.0', 'y: None != 0.5', 'z: missing']
    """
    a, b = flatten(got), flatten(want)
    found = [f"{k}: missing" for k in b.keys() - a.keys()]
    for key in sorted(a.keys() & b.keys()):
        x, y = a[key], b[key]
        both_float = isinstance(x, float) and isinstance(y, float)
        if both_float and math.isclose(x, y, rel_tol=REL, abs_tol=ABS):
            continue
        if not both_float and x == y and type(x) is type(y):
            continue
        found.append(f"{key}: {x!r} != {y!r}")
    return sorted(found)


def _stored() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS.glob("*.toml")))
def test_simulate_report_equals_the_golden_values(name: str) -> None:
    stored = _stored()
    assert name in stored, f"{name}: no golden values; run tests/test_simulate_golden.py"
    assert differences(golden_report(SCENARIOS / f"{name}.toml"), stored[name]) == []


def test_every_golden_entry_is_a_shipped_scenario() -> None:
    assert sorted(_stored()) == sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def _main(argv: list[str]) -> int:
    reports = {p.stem: golden_report(p) for p in sorted(SCENARIOS.glob("*.toml"))}
    if "--check" in argv:
        stored = _stored()
        bad = {name: differences(r, stored.get(name, {})) for name, r in reports.items()}
        for name, found in bad.items():
            for line in found:
                print(f"{name}: {line}")
        return 1 if any(bad.values()) else 0
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(reports, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN.relative_to(ROOT)}: {', '.join(reports)}")
    return 0


if __name__ == "__main__":
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as tests/conftest.py and the CLI set it
    sys.exit(_main(sys.argv[1:]))
