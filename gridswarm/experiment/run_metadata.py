"""The run's metadata: what a recording says about its run, built from its scenario.

:class:`RunMetadata` is the ``gridswarm`` metadata record of a run's MCAP (written by
:class:`gridswarm.recording.mcap.writer.McapRecording`, read back by
:mod:`gridswarm.recording.mcap.reader`) and the ``metadata`` section of the launcher's config; the
report takes its references, droop coefficients and graph from it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

from gridswarm.exceptions import RecordingError

if TYPE_CHECKING:
    from gridswarm.experiment.scenario import Experiment

__all__ = ["RunMetadata", "plain_value"]


@dataclass(frozen=True)
class RunMetadata:
    """What a recording says about its run (the ``gridswarm`` MCAP metadata record).

    Attributes
    ----------
    run : str
        Run id.
    scenario : str
        Scenario name or path, as the run was started with.
    seed : int or None
        Seed of the impairments.
    mode : str
        ``lockstep`` or ``realtime`` (empty if unknown).
    n_dg : int or None
        Number of DGs.
    pins : tuple of int
        Pinned DGs, 1-based.
    edges : tuple of (int, int)
        Communication links ``(j, i)``: DG j sends to DG i.
    mp : tuple of float
        Active-power droop coefficient per DG, rad/s/W.
    ts : float or None
        Control period, s.
    duration : float or None
        Simulated seconds after islanding.
    v_ref, omega_ref : float
        References, V and rad/s.
    wall_s : float or None
        Wall time the run took, s, when the writer knows it.
    created_ns : int
        When the file was started, ns since the Unix epoch.
    versions : dict of str to str
        Package versions of the writer (:func:`package_versions`).
    extra : dict of str to str
        Anything else, kept as is.
    """

    run: str
    scenario: str = ""
    seed: int | None = None
    mode: str = ""
    n_dg: int | None = None
    pins: tuple[int, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    mp: tuple[float, ...] = ()
    ts: float | None = None
    duration: float | None = None
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    wall_s: float | None = None
    created_ns: int = 0
    versions: dict[str, str] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    def to_record(self) -> dict[str, str]:
        """As an MCAP metadata map (string values; non-strings as JSON).

        >>> RunMetadata(run="r", pins=(3,)).to_record()["pins"]
        '[3]'
        """
        out: dict[str, str] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra":
                continue
            out[f.name] = value if isinstance(value, str) else json.dumps(plain_value(value))
        for k, v in self.extra.items():
            out.setdefault(k, str(v))
        return out

    @classmethod
    def from_record(cls, record: Mapping[str, str], source: str = "<metadata>") -> RunMetadata:
        """Parse :meth:`to_record`'s output; unknown keys land in ``extra``.

        >>> RunMetadata.from_record(RunMetadata(run="r", edges=((1, 2),)).to_record()).edges
        ((1, 2),)
        """
        known = {f.name for f in fields(cls)} - {"extra"}
        if "run" not in record:
            raise RecordingError(f"{source}: gridswarm metadata without a run id")
        values: dict[str, Any] = {}
        for name in known & set(record):
            raw = record[name]
            if name in ("run", "scenario", "mode"):
                values[name] = raw
                continue
            try:
                values[name] = json.loads(raw)
            except json.JSONDecodeError:
                raise RecordingError(f"{source}: metadata {name}: not JSON: {raw[:40]!r}") from None
        values["pins"] = tuple(int(x) for x in values.get("pins") or ())
        values["edges"] = tuple((int(a), int(b)) for a, b in values.get("edges") or ())
        values["mp"] = tuple(float(x) for x in values.get("mp") or ())
        values["versions"] = dict(values.get("versions") or {})
        extra = {k: v for k, v in record.items() if k not in known}
        try:
            return cls(**values, extra=extra)
        except TypeError as exc:
            raise RecordingError(f"{source}: bad gridswarm metadata: {exc}") from None

    @classmethod
    def from_experiment(cls, exp: Experiment, run: str, *, seed: int | None = None,
                        mode: str | None = None, scenario: str = "") -> RunMetadata:
        """The metadata of a run of the resolved scenario ``exp``.

        ``seed`` and ``mode`` default to the scenario's ``[run]`` values; ``scenario`` names it
        (default: its file).
        """
        sc = exp.scenario
        n = exp.n_dg
        return cls(
            run=run,
            scenario=scenario or (str(exp.path) if exp.path is not None else ""),
            seed=sc.run.seed if seed is None else seed,
            mode=mode or sc.run.mode,
            n_dg=n,
            pins=tuple(int(x) for x in exp.pins),
            edges=tuple(sorted((int(j), int(i)) for j, i in exp.graph.edges)),
            mp=tuple(float(exp.agent_spec(i).mp) for i in range(1, n + 1)),
            ts=exp.gains.ts,
            duration=sc.run.duration,
            v_ref=exp.gains.v_ref,
            omega_ref=exp.gains.omega_ref,
        )

    def merged(self, updates: Mapping[str, Any]) -> RunMetadata:
        """A copy with the fields in ``updates`` replaced (unknown names go to ``extra``)."""
        known = {f.name for f in fields(self)}
        direct = {k: v for k, v in updates.items() if k in known and k != "extra"}
        for name in ("pins", "mp"):
            if name in direct:
                direct[name] = tuple(direct[name])
        if "edges" in direct:
            direct["edges"] = tuple((int(a), int(b)) for a, b in direct["edges"])
        extra = dict(self.extra)
        extra.update({k: str(v) for k, v in updates.items() if k not in known})
        return replace(self, **direct, extra=extra)


def plain_value(value: Any) -> Any:
    """``value`` with tuples as lists, dict keys as strings and dataclasses as dicts (for JSON)."""
    if isinstance(value, tuple | list):
        return [plain_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): plain_value(v) for k, v in value.items()}
    if hasattr(value, "__dataclass_fields__"):
        return plain_value(asdict(value))
    return value
