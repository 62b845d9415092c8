"""A campaign spec: which microgrids, which modes, which scenarios (a small TOML file).

```toml
name = "default"
output = "data/default"          # the Parquet dataset (relative to the spec file)
report = "REPORT.md"             # written by `campaign run` at the end (optional)
seed = 1                         # microgrid k of every size has seed `seed + k`
sizes = [4, 6, 8]                # N, DGs per microgrid
per_size = 40                    # microgrids per size: one count, or one per entry of sizes
modes = ["envelope", "nominal", "droop"]
step = 1e-3                      # communication step of every scenario (s)
synthesize_timeout = 3600        # s per dcmg call

[generate]                       # `dcmg generate --dgs N --seed S --radius R --spread X`
radius = 0.6
spread = 0.2

[check]                          # campaign.recheck.CheckSettings
corners = 8
random = 8

[[scenarios]]                    # the paper's load-change sequence
name = "steps"
kind = "load_steps"
times = [2.0, 4.0, 8.0]          # s: +I per DG, Y_L × y_factor, Y_L restored
t_end = 10.0
added_current = 1.0              # A
y_factor = 1.1111111111111112
secondary = [false, true]        # run without and with layers.secondary

[[scenarios]]                    # a random load walk inside the envelope
name = "walk"
kind = "walk"
first = 2.0                      # s, first move
hold = 0.5                       # s between moves
t_end = 10.0
step_fraction = 0.25             # std of a move, as a fraction of the envelope width
secondary = [false, true]
limits = [false, true]           # optional: also with the converters' limits on (default: `limits`)

[[scenarios]]                    # issue 22's beyond-rating release
name = "release"
kind = "release"
times = [0.5, 1.5, 3.0]          # s: +I per DG, Y_L × y_factor, both restored (the release)
t_end = 5.0
added_current = 3.0              # A
y_factor = 2.0
step = 1e-4                      # optional: this scenario's communication step (default: `step`)
secondary = [true]
limits = [false, true]
```

A `release` scenario's runs have three more columns (`<prefix>_release_dev_v`,
`_release_band_s`, and with the limits on `_release_bound_v`: campaign.scenarios).

`limits` (top level, default false) is the converters' limit setting of every run
(FMU `limits.enabled`; false = ideal converters, the paper's model and the one the
certificates are about); a scenario's `limits` list overrides it for that scenario, and
every (secondary, limits) pair of a scenario is one run. A run's columns are prefixed
`<name>`, `<name>_sec` (secondary on), `<name>_lim` (limits on), `<name>_sec_lim`.

Modes are data: a mode names a design recipe and a control law, and a design recipe is
the `dcmg synthesize` arguments plus what the binary must support. The built-in tables
`DESIGNS` and `MODES` below are used; a spec may add or replace entries with
`[design.<name>]` / `[mode.<name>]` tables of the same fields, e.g.

```toml
[design.soft]
synthesize = ["--mode", "certified", "--graph", "soft"]
envelope = "none"
[mode.soft]
design = "soft"
control = 1
```

May use: tomllib (and campaign.recheck for the names of the check settings).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import tomllib
from typing import Any, Mapping


class SpecError(ValueError):
    """A spec file is malformed; the message names the field."""


@dataclasses.dataclass(frozen=True)
class DesignRecipe:
    """How to synthesise one kind of design.

    synthesize: arguments of `dcmg synthesize grid.json … -o design.json` (always run with
    `--allow-uncertified`: a failing certificate is recorded, not fatal);
    envelope: the value of `--envelope` to pass when the binary has that option (None: pass
    nothing); needs_envelope: the binary must have `--envelope`, else the task records an
    error row; robust: the design must carry a `robust` block, which is re-checked over
    its box; secondary: also run `dcmg secondary` for the secondary-layer scenarios."""

    name: str
    synthesize: tuple[str, ...]
    envelope: str | None = None
    needs_envelope: bool = False
    robust: bool = False
    secondary: bool = True


@dataclasses.dataclass(frozen=True)
class Mode:
    """One row per (microgrid, mode): the design it simulates and the FMU's control law
    (`control.mode`: 1 = dissipativity, 2 = droop). `secondary_applies` is False where
    `layers.secondary` has no effect (droop), so those scenario variants are not run."""

    name: str
    design: str
    control: int = 1
    secondary_applies: bool = True


DESIGNS: dict[str, DesignRecipe] = {
    # today's `--mode certified`; with a load-envelope designer, its nominal-only variant
    "nominal": DesignRecipe("nominal", ("--mode", "certified", "--graph", "hard"), envelope="none"),
    # the load-envelope design (DESIGN-FORMAT.md `robust` block, local gains with kc)
    "envelope": DesignRecipe("envelope", ("--mode", "certified", "--graph", "hard"),
                             needs_envelope=True, robust=True),
}

MODES: dict[str, Mode] = {
    "envelope": Mode("envelope", design="envelope", control=1),
    "nominal": Mode("nominal", design="nominal", control=1),
    "droop": Mode("droop", design="nominal", control=2, secondary_applies=False),
}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One FMU experiment (see the module doc for the fields of each kind)."""

    name: str
    kind: str  # "load_steps" | "walk" | "release"
    t_end: float
    secondary: tuple[bool, ...] = (False, True)
    limits: tuple[bool, ...] = (False,)
    times: tuple[float, ...] = (2.0, 4.0, 8.0)
    added_current: float = 1.0
    y_factor: float = 1.0 / 0.9
    first: float = 2.0
    hold: float = 0.5
    step_fraction: float = 0.25
    step: float | None = None  # this scenario's communication step (s); None: the spec's

    def variants(self) -> list[Variant]:
        """Every run of this scenario: one per (secondary, limits) pair (module doc)."""
        return [Variant(self.name + ("_sec" if sec else "") + ("_lim" if lim else ""), sec, lim)
                for sec in self.secondary for lim in self.limits]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One run of a scenario: the prefix of its columns, `layers.secondary`, `limits.enabled`."""

    prefix: str
    secondary: bool
    limits: bool = False


# Fields added after datasets were first written, with the default that is the behaviour
# before they existed: a fingerprint leaves out such a field at its default, so the
# datasets of specs that do not use it stay valid (see Spec.fingerprint).
_LATER_SCENARIO_FIELDS = {"limits": (False,), "step": None}
_LATER_SPEC_FIELDS = {"limits": False}


@dataclasses.dataclass(frozen=True)
class Spec:
    """A parsed, checked campaign spec. Paths are absolute."""

    name: str
    output: pathlib.Path
    report: pathlib.Path | None
    seed: int
    sizes: tuple[int, ...]
    per_size: int | tuple[int, ...]
    modes: tuple[Mode, ...]
    designs: dict[str, DesignRecipe]
    scenarios: tuple[Scenario, ...]
    step: float = 1e-3
    radius: float = 0.6
    spread: float = 0.2
    check: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    synthesize_timeout: float = 3600.0
    provisional: bool = False
    source: pathlib.Path | None = None
    limits: bool = False

    def keys(self) -> list[tuple[int, int, str]]:
        """Every (seed, N, mode) of the campaign, sizes outermost."""
        return [(self.seed + k, n, m.name) for n in self.sizes for k in range(self.count(n)) for m in self.modes]

    def count(self, n: int) -> int:
        """Microgrids of size n (`per_size`: one count for every size, or one per size)."""
        if isinstance(self.per_size, int):
            return self.per_size
        return self.per_size[self.sizes.index(n)]

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def fingerprint(self) -> str:
        """Hash of everything that decides a row's values for a given key (generator knobs,
        design recipes, modes, scenarios, step, check settings, the converters' limits), not
        of sizes or counts: a dataset may be extended by a spec with more sizes or
        microgrids, never mixed with rows computed differently. A field added later
        (`_LATER_*`) enters only when it differs from its default, which is what every
        spec meant before the field existed."""
        scenarios = []
        for s in self.scenarios:
            d = dataclasses.asdict(s)
            for k, default in _LATER_SCENARIO_FIELDS.items():
                if d[k] == default:
                    del d[k]
            scenarios.append(d)
        payload = {
            "radius": self.radius,
            "spread": self.spread,
            "step": self.step,
            "check": dict(sorted(self.check.items())),
            "modes": [dataclasses.asdict(m) for m in sorted(self.modes, key=lambda m: m.name)],
            "designs": {k: dataclasses.asdict(v) for k, v in sorted(self.designs.items())
                        if k in {m.design for m in self.modes}},
            "scenarios": scenarios,
        }
        for k, default in _LATER_SPEC_FIELDS.items():
            if getattr(self, k) != default:
                payload[k] = getattr(self, k)
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _get(table: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str, default: Any = ...) -> Any:
    if key not in table:
        if default is ...:
            raise SpecError(f"{where}{key} is missing")
        return default
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind in (int, float)):
        raise SpecError(f"{where}{key} must be {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _bools(t: Mapping[str, Any], key: str, where: str, default: list[bool]) -> tuple[bool, ...]:
    values = tuple(_get(t, key, list, where, default))
    if not values or any(not isinstance(x, bool) for x in values) or len(set(values)) != len(values):
        raise SpecError(f"{where}{key} must be a list of distinct booleans")
    return values


def _scenario(t: Mapping[str, Any], index: int, limits: bool) -> Scenario:
    where = f"scenarios[{index}]."
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = set(t) - known
    if unknown:
        raise SpecError(f"{where} unknown field(s) {sorted(unknown)}")
    name = _get(t, "name", str, where)
    if not name.isidentifier():
        raise SpecError(f"{where}name {name!r} must be an identifier (it prefixes column names)")
    kind = _get(t, "kind", str, where)
    if kind not in ("load_steps", "walk", "release"):
        raise SpecError(f"{where}kind must be 'load_steps', 'walk' or 'release', got {kind!r}")
    step = _get(t, "step", float, where, None)
    if step is not None and not step > 0:
        raise SpecError(f"{where}step must be > 0, got {step!r}")
    sec = _bools(t, "secondary", where, [False, True])
    lim = _bools(t, "limits", where, [limits])
    s = Scenario(
        name=name, kind=kind, t_end=_get(t, "t_end", float, where), secondary=sec, limits=lim,
        times=tuple(float(x) for x in _get(t, "times", list, where, [2.0, 4.0, 8.0])),
        added_current=_get(t, "added_current", float, where, 1.0),
        y_factor=_get(t, "y_factor", float, where, 1.0 / 0.9),
        first=_get(t, "first", float, where, 2.0), hold=_get(t, "hold", float, where, 0.5),
        step_fraction=_get(t, "step_fraction", float, where, 0.25), step=step)
    if kind in ("load_steps", "release") and (len(s.times) != 3 or list(s.times) != sorted(s.times)
                                              or s.times[-1] >= s.t_end):
        raise SpecError(f"{where}times must be 3 increasing times before t_end")
    if kind == "walk" and not (0 < s.first < s.t_end and s.hold > 0 and s.step_fraction > 0):
        raise SpecError(f"{where}needs 0 < first < t_end, hold > 0, step_fraction > 0")
    return s


def load(path: str | pathlib.Path) -> Spec:
    """Parse and check a spec file; paths in it are relative to the file."""
    path = pathlib.Path(path).resolve()
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{path}: {exc}") from exc
    return from_dict(raw, base=path.parent, source=path)


def from_dict(raw: Mapping[str, Any], base: pathlib.Path, source: pathlib.Path | None = None) -> Spec:
    """Build a Spec from parsed TOML (`base`: the directory relative paths start from)."""
    known = {"name", "output", "report", "seed", "sizes", "per_size", "modes", "step", "generate",
             "check", "scenarios", "design", "mode", "synthesize_timeout", "provisional", "limits"}
    unknown = set(raw) - known
    if unknown:
        raise SpecError(f"unknown field(s) {sorted(unknown)}")
    designs = dict(DESIGNS)
    for name, t in _get(raw, "design", dict, "", {}).items():
        where = f"design.{name}."
        designs[name] = DesignRecipe(
            name=name, synthesize=tuple(str(a) for a in _get(t, "synthesize", list, where)),
            envelope=_get(t, "envelope", str, where, None) if t.get("envelope") is not None else None,
            needs_envelope=_get(t, "needs_envelope", bool, where, False), robust=_get(t, "robust", bool, where, False),
            secondary=_get(t, "secondary", bool, where, True))
    modes_table = dict(MODES)
    for name, t in _get(raw, "mode", dict, "", {}).items():
        where = f"mode.{name}."
        modes_table[name] = Mode(name=name, design=_get(t, "design", str, where),
                                 control=_get(t, "control", int, where, 1),
                                 secondary_applies=_get(t, "secondary_applies", bool, where, True))
    names = _get(raw, "modes", list, "", ["nominal", "droop"])
    if not names or len(set(names)) != len(names):
        raise SpecError("modes must name at least one mode, each once")
    modes = []
    for m in names:
        if m not in modes_table:
            raise SpecError(f"modes: unknown mode {m!r} (known: {sorted(modes_table)})")
        if modes_table[m].design not in designs:
            raise SpecError(f"mode.{m}: unknown design {modes_table[m].design!r} (known: {sorted(designs)})")
        if modes_table[m].control not in (1, 2):
            raise SpecError(f"mode.{m}.control must be 1 (dissipativity) or 2 (droop)")
        modes.append(modes_table[m])
    sizes = tuple(_get(raw, "sizes", list, ""))
    if not sizes or any(not isinstance(n, int) or isinstance(n, bool) or n < 2 for n in sizes) or len(set(sizes)) != len(sizes):
        raise SpecError("sizes must be distinct integers >= 2")
    per_size = _get(raw, "per_size", (int, list), "")
    if isinstance(per_size, bool):
        raise SpecError("per_size must be one integer or a list of integers, one per size")
    if isinstance(per_size, list):
        if len(per_size) != len(sizes) or any(not isinstance(c, int) or isinstance(c, bool) for c in per_size):
            raise SpecError(f"per_size must be one integer or a list of {len(sizes)} integers, one per size")
        per_size = tuple(per_size)
    if min(per_size if isinstance(per_size, tuple) else (per_size,)) < 1:
        raise SpecError("per_size must be >= 1")
    seed = _get(raw, "seed", int, "", 1)
    if seed < 0:
        raise SpecError("seed must be >= 0")
    gen = _get(raw, "generate", dict, "", {})
    check = dict(_get(raw, "check", dict, "", {}))
    from .recheck import CheckSettings  # the check table must name CheckSettings fields

    allowed = {f.name for f in dataclasses.fields(CheckSettings)}
    if set(check) - allowed:
        raise SpecError(f"check: unknown field(s) {sorted(set(check) - allowed)} (known: {sorted(allowed)})")
    limits = _get(raw, "limits", bool, "", False)
    scen = _get(raw, "scenarios", list, "")
    scenarios = tuple(_scenario(t, i, limits) for i, t in enumerate(scen))
    if len({s.name for s in scenarios}) != len(scenarios):
        raise SpecError("scenarios: names must be distinct")
    prefixes = [v.prefix for s in scenarios for v in s.variants()]
    if len(set(prefixes)) != len(prefixes):
        raise SpecError(f"scenarios: two runs would share column names ({sorted(prefixes)}); rename a scenario")
    step = _get(raw, "step", float, "", 1e-3)
    if not step > 0:
        raise SpecError("step must be > 0")
    output = base / _get(raw, "output", str, "")
    report = raw.get("report")
    return Spec(
        name=_get(raw, "name", str, ""), output=output.resolve(),
        report=None if report is None else (base / str(report)).resolve(),
        seed=seed, sizes=sizes, per_size=per_size, modes=tuple(modes), designs=designs,
        scenarios=scenarios, step=step, radius=_get(gen, "radius", float, "generate.", 0.6),
        spread=_get(gen, "spread", float, "generate.", 0.2), check=check,
        synthesize_timeout=_get(raw, "synthesize_timeout", float, "", 3600.0),
        provisional=bool(raw.get("provisional", False)), source=source, limits=limits)
