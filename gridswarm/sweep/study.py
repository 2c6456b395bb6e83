"""Study files: a base scenario, what to vary, and every run of the study resolved and checked.

A study is a TOML file::

    name = "loss"                          # study id (default: the file's stem)
    base = "../scenarios/ring5_pin3.toml"  # relative to the study file
    repeat = 10                            # seeds per point: run.seed = base seed + 0..9
    metrics = ["rate_v", "rate_f"]         # what to plot (any scalar column of the results)

    [grid]                                 # every combination of these values is a point
    "control.pins" = [[3], [1, 3]]
    "link.*.loss" = [0.0, 0.3, 0.6]

    [[point]]                              # points outside the grid
    label = "DG2 and DG4"                  # optional: a column of its own (alone: the base)
    "control.pins" = [2, 4]
    "link.*.loss" = 0.3

``axes`` (optional) names the varied key paths (or ``"label"``) the plots draw against; by
default every varied key path.

A key path addresses a field of the scenario document: ``"run.ts"``, ``"control.pins"``,
``"plant.r_n"``; ``"event.0.t"`` is a field of the first ``[[event]]`` (``load`` likewise);
``"plant.dg.3.mp"`` the ``[[plant.dg]]`` entry of DG 3 (added if missing); ``"link.2-3.delay"``,
``"link.*.loss"`` (every DG link), ``"link.plant-*.delay"`` (every measurement path) or
``"link.plant-2.loss"`` a field of a ``[[link]]`` entry that the study appends after the base's
own entries, so that it wins over them (the link model applies entries in order).

Each override is applied to the raw document (the TOML read as tables) and every resolved run is
validated by the scenario loader itself (:func:`gridswarm.experiment.scenario.parse_scenario` and
:func:`gridswarm.experiment.scenario.resolve`) before anything runs; a problem is one
:class:`~gridswarm.exceptions.StudyError` line naming the study file, the key path and the value.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import msgspec
import tomli_w

from bus.exceptions import BusError
from bus.keys import PLANT, Link
from gridswarm.exceptions import ScenarioError, StudyError
from gridswarm.experiment.scenario import Experiment, parse_scenario, resolve
from gridswarm.files import read_input

__all__ = [
    "LABEL", "MAX_KEY_PARTS", "MAX_RUNS", "Doc", "Run", "Study", "StudyFile", "apply_override",
    "load_study", "scenario_key",
]

MAX_RUNS = 10_000
"""Most runs one study may expand into (grid points and points, times ``repeat``): counted
before anything is expanded, so a grid of 10^6 points costs one line, not an hour."""
MAX_KEY_PARTS = 8
"""Most parts of a key path (the deepest scenario field, ``plant.dg.3.mp``, has 4)."""
_MAX_NESTING = 8  # most levels of arrays / tables in one value of a study

_Name = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
LABEL = "label"
"""A ``[[point]]``'s own name, a column of the results (not a key path)."""
# arrays of tables addressed by a field, not a position
_KEYED: dict[tuple[str, ...], str] = {("plant", "dg"): "index"}
# arrays of tables addressed by position, created empty where the base has none
_ARRAYS: dict[tuple[str, ...], str] = {("event",): "[[event]]", ("load",): "[[load]]"}
Doc = dict[str, object]
"""A scenario document as TOML reads it: tables of values, arrays and tables."""


class StudyFile(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """The study file as written (see the module docstring)."""

    base: str
    name: _Name | None = None
    repeat: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 1
    metrics: list[str] = msgspec.field(default_factory=lambda: ["rate_v", "rate_f"])
    axes: list[str] | None = None
    grid: dict[str, object] = msgspec.field(default_factory=dict)
    point: list[dict[str, object]] = msgspec.field(default_factory=list)


@dataclass(frozen=True)
class Run:
    """One run of a study: a point of the grid (or a ``[[point]]``) with one seed.

    Attributes
    ----------
    index : int
        Position in the study (grid points first, in order, then the ``[[point]]`` entries;
        the seeds of a point are consecutive).
    values : dict
        Key path -> the value this run gives it (every varied key path of the study).
    seed : int
        ``run.seed`` of the resolved scenario.
    text : str
        The resolved scenario as TOML (what the run is given, and what its folder keeps).
    key : str
        Content hash of the resolved scenario (hex): the run's identity for ``--resume``.
    """

    index: int
    values: dict[str, object]
    seed: int
    text: str
    key: str

    @property
    def folder_name(self) -> str:
        """``p0007-s3-<key[:10]>``: readable, and unique by content."""
        return f"p{self.index:04d}-s{self.seed}-{self.key[:10]}"


@dataclass(frozen=True)
class Study:
    """A study file read, checked and expanded into its runs."""

    path: Path
    name: str
    base: Path
    repeat: int
    metrics: tuple[str, ...]
    varied: tuple[str, ...]
    axes: tuple[str, ...]
    runs: tuple[Run, ...]
    experiment: Experiment
    """The base scenario, resolved (for what the metrics of a report will be)."""


def load_study(
    path: str | Path, metric_columns: Callable[[Experiment], frozenset[str]] | None = None
) -> Study:
    """Read a study file, apply every point's overrides and validate every resolved run.

    Parameters
    ----------
    path : str or Path
        The study TOML file.
    metric_columns : callable, optional
        The column names a report of the base experiment has; ``metrics`` must be among them.

    Raises
    ------
    StudyError
        One line naming the file, the key path and what is wrong; nothing has run.
    """
    path = Path(path)
    spec = _decode(path)
    where = str(path)
    base_path = Path(spec.base) if Path(spec.base).is_absolute() else path.parent / spec.base
    base_doc, base_exp = _read_base(base_path, path)
    _absolute_graph(base_doc, base_path)
    varied = _varied(spec, where)
    _check_count(spec, where)
    if spec.repeat > 1 and "run.seed" in varied:
        raise StudyError(f"{where}: repeat: give either repeat > 1 or a varied run.seed, not both")
    if metric_columns is not None:
        metrics_known = metric_columns(base_exp)
        for k, metric in enumerate(spec.metrics):
            if metric not in metrics_known:
                raise StudyError(
                    f"{where}: metrics[{k}]: {metric!r} is not a scalar of the report "
                    f"(e.g. {', '.join(sorted(metrics_known, key=_depth)[:6])}, ...)"
                )
    for k, axis in enumerate(spec.axes or ()):
        if axis not in varied:
            raise StudyError(f"{where}: axes[{k}]: {axis!r} is not varied by the study "
                             f"(varied: {', '.join(varied) or 'nothing'})")
    if not spec.grid and not spec.point:
        raise StudyError(f"{where}: nothing to run: give a [grid] or a [[point]] "
                         "(a [[point]] with only a label runs the base)")
    _check_each_value(spec, base_doc, where)
    runs = _expand(spec, base_doc, varied, where)
    return Study(
        path=path, name=spec.name or _stem(path), base=base_path, repeat=spec.repeat,
        metrics=tuple(spec.metrics), varied=varied,
        axes=tuple(spec.axes) if spec.axes is not None else varied, runs=tuple(runs),
        experiment=base_exp,
    )


def apply_override(doc: Doc, key_path: str, value: object) -> None:
    """Set ``key_path`` to ``value`` in a raw scenario document (in place).

    Examples
    --------
    >>> doc = {"run": {"ts": 5e-4}, "link": [{"from": 2, "to": 3, "loss": 0.1}]}
    >>> apply_override(doc, "run.ts", 1e-3)
    >>> apply_override(doc, "link.*.loss", 0.2)
    >>> apply_override(doc, "link.*.delay", 0.001)
    >>> doc["run"]["ts"], doc["link"][1]
    (0.001, {'from': '*', 'to': '*', 'loss': 0.2, 'delay': 0.001})
    >>> apply_override(doc, "plant.dg.3.mp", 1e-4)
    >>> doc["plant"]
    {'dg': [{'index': 3, 'mp': 0.0001}]}
    >>> apply_override(doc, "run.ts.x", 1)
    Traceback (most recent call last):
    ...
    ValueError: run.ts: is a value, not a table
    """
    parts = key_path.split(".", MAX_KEY_PARTS)
    if len(parts) > MAX_KEY_PARTS:
        raise ValueError(f"{key_path[:40]!r}...: a key path of more than {MAX_KEY_PARTS} parts "
                         "(no scenario field is that deep)")
    if any(not p for p in parts):
        raise ValueError(f"{key_path!r}: an empty part in the key path")
    if parts[0] == "link":
        _override_link(doc, parts, value)
        return
    node: object = doc
    for depth, part in enumerate(parts[:-1]):
        here = ".".join(parts[: depth + 1])
        node = _child(node, part, here, tuple(parts[:depth]))
    last = parts[-1]
    if isinstance(node, list):
        raise ValueError(f"{'.'.join(parts[:-1])}: an array of tables; name an entry")
    if not isinstance(node, dict):
        raise ValueError(f"{'.'.join(parts[:-1])}: is a value, not a table")
    node[last] = value


def scenario_key(text: str) -> str:
    """Content hash of a resolved scenario's text: the identity of a run (sha256, hex).

    The text is the canonical TOML :func:`load_study` writes, so the same resolved scenario
    always has the same key.
    """
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------------- internals


def _decode(path: Path) -> StudyFile:
    try:
        raw = read_input(path, what="study file")
    except FileNotFoundError:
        raise StudyError(f"{path}: no such study file") from None
    except ValueError as exc:  # not a regular file, or too large
        raise StudyError(str(exc)) from None
    except OSError as exc:
        raise StudyError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        spec = msgspec.toml.decode(raw.decode(), type=StudyFile)
    except UnicodeDecodeError:
        raise StudyError(f"{path}: not a text file (not UTF-8)") from None
    except msgspec.ValidationError as exc:
        problem, sep, at = str(exc).rpartition(" - at `")
        where = at.rstrip("`").removeprefix("$.") if sep else ""
        raise StudyError(f"{path}: {where + ': ' if where else ''}{problem or exc}") from None
    except msgspec.DecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {_first_line(exc)}") from None
    except RecursionError:
        raise StudyError(f"{path}: arrays or tables nested too deeply") from None
    if spec.name in (".", ".."):
        raise StudyError(f"{path}: name: {spec.name!r} is not a folder name "
                         "(letters, digits, '_', '-' and '.', not '.' or '..')")
    for where, value in [*spec.grid.items(), *((f"point[{k}]", p) for k, p in
                                                enumerate(spec.point))]:
        if _nesting(value) > _MAX_NESTING:
            raise StudyError(f"{path}: {where}: arrays or tables nested more than "
                             f"{_MAX_NESTING} deep")
    return spec


def _read_base(base_path: Path, study_path: Path) -> tuple[Doc, Experiment]:
    """The base scenario as a raw document and resolved; a StudyError naming what is wrong."""
    where = f"{study_path}: base"
    if base_path.exists() and base_path.resolve() == study_path.resolve():
        raise StudyError(f"{where}: names the study file itself; give a scenario file")
    try:
        base_text = read_input(base_path, what="scenario").decode()
        base_doc = tomllib.loads(base_text)
        if "base" in base_doc and isinstance(base_doc["base"], str):
            raise StudyError(f"{where}: {base_path} is a study file (it has a base), "
                             "not a scenario")
        base_exp = resolve(parse_scenario(base_text, str(base_path)), base_text, base_path)
    except StudyError:
        raise
    except FileNotFoundError:
        raise StudyError(f"{where}: no such scenario file: {base_path}") from None
    except UnicodeDecodeError:
        raise StudyError(f"{where}: {base_path} is not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{where}: {base_path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise StudyError(f"{where}: {base_path}: arrays or tables nested too deeply") from None
    except ScenarioError as exc:
        raise StudyError(f"{where}: {exc}") from None
    except ValueError as exc:  # not a regular file, or too large
        raise StudyError(f"{where}: {exc}") from None
    except OSError as exc:
        raise StudyError(f"{where}: cannot read {base_path}: {exc.strerror or exc}") from None
    return base_doc, base_exp


def _check_count(spec: StudyFile, where: str) -> None:
    """Refuse a study of more than :data:`MAX_RUNS` runs, counted without expanding it."""
    sizes = [len(v) for v in _grid(spec).values()]
    points = (math.prod(sizes) if sizes else 0) + len(spec.point)
    n = points * spec.repeat
    if n > MAX_RUNS:
        shape = " x ".join(map(str, sizes)) or "0"
        raise StudyError(
            f"{where}: {n:,} runs (grid {shape} + {len(spec.point)} points, x repeat "
            f"{spec.repeat}); at most {MAX_RUNS:,} in one study: split it or vary less"
        )


def _nesting(value: object) -> int:
    """Levels of arrays / tables in ``value`` (iterative: any depth is safe to measure)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth > _MAX_NESTING:
            break
        if isinstance(node, dict):
            stack += [(v, depth + 1) for v in node.values()]
        elif isinstance(node, list):
            stack += [(v, depth + 1) for v in node]
    return deepest


def _first_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _stem(path: Path) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem)[:64].strip(".")
    return stem or "study"


def _varied(spec: StudyFile, where: str) -> tuple[str, ...]:
    names = list(spec.grid)
    for name in [*names, *(n for p in spec.point for n in p)]:
        if not name.isprintable() or any(c.isspace() for c in name):
            raise StudyError(f"{where}: {json.dumps(name)[:60]}: a key path has no spaces or "
                             "control characters (e.g. \"link.*.loss\")")
        if name.count(".") >= MAX_KEY_PARTS:
            raise StudyError(f"{where}: {name[:40]!r}...: a key path of {name.count('.') + 1} "
                             f"parts; at most {MAX_KEY_PARTS} (no scenario field is that deep)")
    for name, values in spec.grid.items():
        if not isinstance(values, list):
            raise StudyError(f'{where}: grid."{name}": expected a list of values, got '
                             f"{type(values).__name__}")
        if not values:
            raise StudyError(f'{where}: grid."{name}": an empty list (give at least one value)')
    for k, point in enumerate(spec.point):
        if not point:
            raise StudyError(f"{where}: point[{k}]: empty; give a key path or a label")
        if not isinstance(point.get(LABEL, ""), str):
            raise StudyError(f"{where}: point[{k}].label: expected a string")
        names += [n for n in point if n not in names]
    return tuple(names)


def _check_each_value(spec: StudyFile, base_doc: dict, where: str) -> None:
    """Each grid value alone on the base: names the key path and value of the first bad one."""
    for key_path, values in _grid(spec).items():
        for k, value in enumerate(values):
            _resolved(base_doc, {key_path: value}, f'{where}: grid."{key_path}"[{k}] = {value!r}')
    for k, point in enumerate(spec.point):
        _resolved(base_doc, _paths(point), f"{where}: point[{k}]")


def _expand(spec: StudyFile, base_doc: dict, varied: tuple[str, ...], where: str) -> list[Run]:
    grid = _grid(spec)
    grid_keys = list(grid)
    points = [dict(zip(grid_keys, combo, strict=True))
              for combo in itertools.product(*grid.values())] if grid_keys else []
    labels = [f"{where}: grid point {p}" for p in points]
    points += [dict(p) for p in spec.point]
    labels += [f"{where}: point[{k}]" for k in range(len(spec.point))]
    base_seed = int(base_doc.get("run", {}).get("seed", 0))
    runs: list[Run] = []
    seen: set[str] = set()
    for index, (label, overrides) in enumerate(zip(labels, points, strict=True)):
        values = {name: overrides.get(name, _lookup(base_doc, name)) for name in varied}
        for r in range(spec.repeat):
            seed = base_seed + r if spec.repeat > 1 else None
            doc = _resolved(base_doc, _paths(overrides), label, seed=seed)
            text = tomli_w.dumps(doc)
            key = scenario_key(text)
            if key in seen:
                continue  # the same scenario twice (e.g. a [[point]] inside the grid): run once
            seen.add(key)
            runs.append(Run(index=index, values=values,
                            seed=int(doc.get("run", {}).get("seed", 0)), text=text, key=key))
    return runs


def _grid(spec: StudyFile) -> dict[str, list[object]]:
    """The grid's value lists (:func:`_varied` has refused any entry that is not a list)."""
    return {name: values for name, values in spec.grid.items() if isinstance(values, list)}


def _paths(point: dict) -> dict:
    """A point's key paths (its label left out)."""
    return {k: v for k, v in point.items() if k != LABEL}


def _resolved(base_doc: dict, overrides: dict, label: str, seed: int | None = None) -> dict:
    """The base document with ``overrides`` (and the seed) applied, checked by the loader."""
    doc = copy.deepcopy(base_doc)
    try:
        for key_path, value in overrides.items():
            apply_override(doc, key_path, value)
        if seed is not None:
            apply_override(doc, "run.seed", seed)
        text = tomli_w.dumps(doc)
        resolve(parse_scenario(text, "scenario"), text)
    except (ValueError, TypeError) as exc:  # ScenarioError is a ValueError
        message = _first_line(exc).removeprefix("scenario: ").removeprefix("<scenario>: ")
        raise StudyError(f"{label}: {message}") from None
    return doc


def _child(node: object, part: str, here: str, parents: tuple[str, ...]) -> object:
    if isinstance(node, dict):
        array = (*parents, part) in _KEYED or (*parents, part) in _ARRAYS
        return node.setdefault(part, [] if array else {})
    if isinstance(node, list):
        field = _KEYED.get(parents)
        if not part.lstrip("-").isdigit() or len(part) > 6:
            raise ValueError(f"{here}: an array of tables needs a number here")
        number = int(part)
        if field is not None:
            for entry in node:
                if isinstance(entry, dict) and entry.get(field) == number:
                    return entry
            node.append({field: number})
            return node[-1]
        if not 0 <= number < len(node):
            what = _ARRAYS.get(parents, ".".join(parents))
            raise ValueError(f"{here}: the base has {len(node)} {what} entries "
                             f"(numbered from 0{f' to {len(node) - 1}' if node else ''})")
        return node[number]
    raise ValueError(f"{here.rpartition('.')[0]}: is a value, not a table")


def _override_link(doc: Doc, parts: list[str], value: object) -> None:
    if len(parts) != 3:
        raise ValueError(f"{'.'.join(parts)}: a link key path is link.FROM-TO.FIELD")
    src, dst = _link_ends(parts[1])
    links = doc.setdefault("link", [])
    if not isinstance(links, list):
        raise ValueError("link: is not an array of tables")
    last = links[-1] if links else None
    if isinstance(last, dict) and last.get("from", "*") == src and last.get("to", "*") == dst:
        last[parts[2]] = value  # the same as appending: the last entry wins either way
    else:
        links.append({"from": src, "to": dst, parts[2]: value})


def _link_ends(text: str) -> tuple[int | str, int | str]:
    """``"2-3"`` -> (2, 3); ``"*"`` -> ("*", "*"); ``"plant-*"`` -> ("plant", "*")."""
    if text == "*":
        return "*", "*"
    src, sep, dst = text.partition("-")
    if sep and "*" in (src, dst):
        ends = []
        for end in (src, dst):
            ends.append(end if end in ("*", "plant") else _dg_of(end, text))
        return ends[0], ends[1]
    try:
        link = Link.parse(text)
    except BusError as exc:
        raise ValueError(str(exc)) from None
    return ("plant" if link.src == PLANT else link.src), link.dst


def _dg_of(end: str, text: str) -> int:
    if not end.isdigit():
        raise ValueError(f"link {text!r}: expected FROM-TO with DG numbers, '*' or plant")
    return int(end)


def _depth(name: str) -> tuple[int, str]:
    return name.count("."), name


def _absolute_graph(doc: dict, base_path: Path) -> None:
    """An edge-list file (or a system file) named by the base is made absolute: runs live in
    other folders."""
    from gridswarm.experiment.scenario import is_system_file
    from selector import graphs

    run = doc.get("run")
    if isinstance(run, dict):
        system = run.get("system")
        if isinstance(system, str) and is_system_file(system) and not Path(system).is_absolute():
            run["system"] = str((base_path.parent / system).resolve())
    control = doc.get("control")
    if not isinstance(control, dict):
        return
    name = control.get("graph")
    if isinstance(name, str) and name not in graphs.BUILTIN and not Path(name).is_absolute():
        control["graph"] = str((base_path.parent / name).resolve())


def _lookup(doc: Doc, key_path: str) -> object:
    """The base's own value at a key path (None where the base leaves it to the default)."""
    node: object = doc
    for part in key_path.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return None
    return node
