"""Golden values of our own model: ``gridswarm simulate`` of every shipped scenario, pinned.

::

    scenarios/*.toml --simulate--> Trajectory --build_report--> report
                                                                  |  the keys in GOLDEN_KEYS
    tests/golden/simulate_reports.json  <--- equal within each ----+
                                             figure's tolerance (TOLERANCES)
    OPENBLAS_CORETYPE = Haswell | SkylakeX | Zen  --> the same check in a subprocess, each

The plant and the control law are deterministic, so any change to the numbers a scenario
produces is either a bug or a change of the model: this test makes it visible. When the model
changes on purpose, regenerate the file and commit it with the change that explains it::

    .venv/bin/python tests/test_simulate_golden.py          # rewrites tests/golden/*.json

(add ``--check`` to only compare). The values depend, in their last digits, on the BLAS kernel
the CPU gets (OpenBLAS picks Haswell, Zen or SkylakeX code at run time, whose sums round
differently): each figure is compared within a tolerance that fits it (:data:`TOLERANCES`, a
relative part and an absolute floor in the figure's unit, 25 to 1000 times the spread between
kernels), tight enough that a parameter changed by 1e-6 of its value shows (a secondary gain
moves the frequency overshoots by 2e-9 to 3e-9 per unit, 20 to 30 times their tolerance). Only the
scalar figures of merit and the per-DG final values
are pinned; run ids, paths and wall-clock times are not, and figures added to the report after
the file was written are not compared until it is regenerated. How these values compare with the
figures printed in the paper is a separate matter, kept in ``tests/test_paper_figures.py``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
GOLDEN = Path(__file__).resolve().parent / "golden" / "simulate_reports.json"

GOLDEN_KEYS = ("pins", "t_end", "t_settle_v", "t_settle_f", "rate_v", "rate_f",
               "sharing_error", "dg", "relay_violations")  # fmt: skip
"""Report keys that are pinned (the others are run ids, paths, wall times or added later)."""

TICK = "tick"
"""An absolute tolerance of one control period ``ts`` (a time sampled at the ticks)."""

TOLERANCES: tuple[tuple[str, float, float | str], ...] = (
    # (leaf name, relative, absolute floor in the figure's unit): the spread between the
    # Haswell, Zen and SkylakeX kernels of OpenBLAS is quoted after each
    ("v_od", 1e-10, 1e-8),  # V, of 380 V: spread 3e-11 V
    ("omega", 1e-10, 1e-9),  # rad/s, of 314 rad/s: spread 2e-12 rad/s
    ("P", 1e-9, 1e-6),  # W, of about 10 kW: spread 1e-8 W
    ("Q", 1e-9, 1e-6),  # var: spread 1.3e-8 var
    ("overshoot_v", 1e-9, 1e-10),  # per unit of the largest error at t = 0 (a few V): 4e-12
    ("overshoot_f", 1e-9, 1e-10),  # per unit of the largest frequency error at t = 0: 2e-12
    ("sharing_error", 1e-9, 1e-10),  # rad/s, a spread of mP P (near 0 once shared): 1e-12
    ("extreme", 1e-9, 1e-8),  # a relay violation's extreme value, V or rad/s
    ("t_settle_v", 0.0, TICK),  # s: the last tick outside the band may move by one
    ("t_settle_f", 0.0, TICK),
    ("t_first", 0.0, TICK),
    ("t_last", 0.0, TICK),
    ("t_end", 1e-12, 0.0),  # s: a whole number of ticks
)
"""Tolerance of each float figure, by its leaf name: the larger of the relative part of the
golden value and the floor; ``rate_*`` follow ``t_settle_*`` (a rate is
``ln(100) / t_settle``). A float leaf not named here is compared at a relative 1e-12."""


def golden_report(scenario: Path) -> dict:
    """The pinned part of ``gridswarm simulate``'s report of one scenario file."""
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.metrics import build_report
    from gridswarm.experiment.scenario import load_scenario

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


def tolerance(key: str, want: float, ts: float) -> float:
    """The largest difference accepted for the float at ``key`` whose golden value is ``want``,
    in a scenario of control period ``ts`` (see :data:`TOLERANCES`).

    >>> tolerance("dg.DG1.final.v_od", 380.0, 5e-4)  # 1e-10 of 380 V
    3.8e-08
    >>> tolerance("dg.DG1.final.P", 787.0, 5e-4)  # below 1 kW: the floor, 1 uW
    1e-06
    >>> tolerance("dg.DG2.overshoot_v", 1.6e-10, 5e-4)  # near zero: the floor
    1e-10
    >>> tolerance("t_settle_v", 0.148, 5e-4) > 5e-4  # one tick, and a rounding's margin
    True
    >>> round(tolerance("rate_v", 31.1, 5e-4), 3)  # what one tick more or less changes
    0.105
    """
    leaf = key.rsplit(".", 1)[-1]
    if leaf.startswith("rate_"):  # ln(100) / t: one tick moves it by at most rate^2 ts / ln 100
        return max(1e-9 * abs(want), 1.001 * want * want * ts / math.log(100.0))
    for name, rel, floor in TOLERANCES:
        if leaf == name:
            return max(rel * abs(want), 1.001 * ts if floor == TICK else float(floor))
    return 1e-12 * abs(want)


def differences(got: dict, want: dict, ts: float = 0.0) -> list[str]:
    """Every leaf of ``want`` that ``got`` lacks or holds otherwise (floats beyond their
    :func:`tolerance` for control period ``ts``, others at all). Leaves only ``got`` has are
    figures added since: not compared.

    >>> differences({"x": 1.0 + 1e-13, "n": [1], "new": 2}, {"x": 1.0, "n": [1]})
    []
    >>> differences({"x": 1.1, "y": None}, {"x": 1.0, "y": 0.5, "z": 1})
    ['x: 1.1 != 1.0 (tolerance 1e-12)', 'y: None != 0.5', 'z: missing']
    >>> differences({"t_settle_v": 0.1485}, {"t_settle_v": 0.148}, ts=5e-4)  # one tick
    []
    >>> differences({"t_settle_v": 0.149}, {"t_settle_v": 0.148}, ts=5e-4)
    ['t_settle_v: 0.149 != 0.148 (tolerance 0.0005)']
    """
    a, b = flatten(got), flatten(want)
    found = [f"{k}: missing" for k in b.keys() - a.keys()]
    for key in sorted(a.keys() & b.keys()):
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float):
            tol = tolerance(key, y, ts)
            if abs(x - y) <= tol:
                continue
            found.append(f"{key}: {x!r} != {y!r} (tolerance {tol:.3g})")
        elif x != y or type(x) is not type(y):
            found.append(f"{key}: {x!r} != {y!r}")
    return sorted(found)


def _ts(scenario: Path) -> float:
    from gridswarm.experiment.scenario import load_scenario

    return load_scenario(scenario).gains.ts


def _stored() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS.glob("*.toml")))
def test_simulate_report_equals_the_golden_values(name: str) -> None:
    stored = _stored()
    assert name in stored, f"{name}: no golden values; run tests/test_simulate_golden.py"
    path = SCENARIOS / f"{name}.toml"
    assert differences(golden_report(path), stored[name], _ts(path)) == []


def test_every_golden_entry_is_a_shipped_scenario() -> None:
    assert sorted(_stored()) == sorted(p.stem for p in SCENARIOS.glob("*.toml"))


PERTURBED = "ring5_pin3"
"""The scenario the tolerances are shown to be tight on."""


@pytest.mark.slow
@pytest.mark.parametrize("change", ["control.c_v", "plant.dg2.mp"])
def test_a_parameter_changed_by_1e6_of_its_value_is_a_difference(change: str, tmp_path) -> None:
    """The tolerances pass the BLAS kernels' rounding, not a change of the model: the secondary
    control's voltage gain, or DG2's droop coefficient (ring5: 9.4e-5 rad/s/W), 1e-6 off."""
    text = (SCENARIOS / f"{PERTURBED}.toml").read_text()
    if change == "control.c_v":
        assert "c_v = 400.0\n" in text
        text = text.replace("c_v = 400.0\n", f"c_v = {400.0 * (1 + 1e-6)!r}\n")
    else:
        text += f"\n[[plant.dg]]\nindex = 2\nmp = {9.4e-5 * (1 + 1e-6)!r}\n"
    path = tmp_path / f"{PERTURBED}.toml"
    path.write_text(text)
    assert differences(golden_report(path), _stored()[PERTURBED], _ts(path)) != []


def _kernel_runs(coretype: str) -> bool:
    """Whether OpenBLAS's ``coretype`` kernels run on this CPU (SkylakeX needs AVX-512: a CPU
    without it dies of an illegal instruction)."""
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype}
    probe = subprocess.run([sys.executable, "-c", "import numpy as np; np.linalg.inv(np.eye(9)"
                            " + 1.0) @ np.ones((9, 9))"], env=env, capture_output=True,
                           timeout=120)  # fmt: skip
    if probe.returncode == -signal.SIGILL:
        return False
    assert probe.returncode == 0, probe.stderr.decode(errors="replace")[-500:]
    return True


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.parametrize("coretype", ["Haswell", "SkylakeX", "Zen"])
def test_golden_values_hold_under_each_blas_kernel(coretype: str) -> None:
    """``--check`` in a subprocess with OpenBLAS forced to one kernel: no difference.

    The golden file was written with the SkylakeX (AVX-512) kernel; on a CPU that lacks
    AVX-512 that kernel cannot run, and its case is skipped.
    """
    if not _kernel_runs(coretype):
        pytest.skip(f"this CPU cannot run OpenBLAS's {coretype} kernel (illegal instruction)")
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype, "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    done = subprocess.run([sys.executable, __file__, "--check"], env=env, capture_output=True,
                          text=True, timeout=900, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, f"{coretype}:\n{done.stdout[-3000:]}{done.stderr[-2000:]}"


def _main(argv: list[str]) -> int:
    reports = {p.stem: golden_report(p) for p in sorted(SCENARIOS.glob("*.toml"))}
    if "--check" in argv:
        stored = _stored()
        bad = {name: differences(r, stored.get(name, {}), _ts(SCENARIOS / f"{name}.toml"))
               for name, r in reports.items()}
        for name, found in bad.items():
            for line in found:
                print(f"{name}: {line}")
        return 1 if any(bad.values()) else 0
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(reports, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN.relative_to(ROOT)}: {', '.join(reports)}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as tests/conftest.py and the CLI set it
    sys.exit(_main(sys.argv[1:]))
