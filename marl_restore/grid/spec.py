"""Feeder specs: a stock OpenDSS feeder turned into a restoration case (``feeders/*.yaml``).

Structural checks happen here (keys, types, duplicates, OpenDSS name characters, every DER in a
microgrid, every microgrid with a grid-forming unit, every switched element used once); names of
buses, lines and loads are checked against the compiled circuit by
:class:`marl_restore.grid.RestorationGrid`.
Every error is a :class:`SpecError` whose one-line message names the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..safe_load import UnreadableFile, load_yaml

COUPLING_MODES = ("networked", "isolated")
RATING_MODES = ("normal", "emergency", "ignore")
DER_RATINGS = ("per_phase", "total")
DER_MODES = ("grid_forming", "pq")
LOAD_MODELS = ("constant_power", "stock")
REGULATOR_TAPS = ("base_case", "neutral")
CAPACITOR_STATES = ("base_case", "open", "closed")
WEIGHT_MODES = ("spec", "uniform")  # spec: the priority weights as written; uniform: every load weighs 1


class SpecError(ValueError):
    """A feeder spec is wrong. The message names the file and the key."""


# Every name and path of a spec ends up in an OpenDSS command line (``new generator.{name} bus1={bus}.1.2.3``,
# ``compile "{master}"``), where spaces, '=', quotes, brackets, '!' and '//' comments, '@' variables and
# '.' (class.name, bus.node) have a meaning. Names are held to the characters the stock feeders use.
_NAME = "[a-z0-9_-]+"
_PART = r"(?!\.\.?(/|$))[a-z0-9_.-]+"  # a path component, not . or ..
DSS_FORMS = {  # form -> (pattern, what the value is not)
    "name": (_NAME, "an OpenDSS name (letters, digits, _ - only)"),
    "bus": (rf"{_NAME}(\.[0-9]+)*", "an OpenDSS bus (letters, digits, _ - then optional .node numbers)"),
    "element": (rf"[a-z]+\.{_NAME}", "an OpenDSS element (Class.name such as Line.sw1; letters, digits, _ - only)"),
    "line": (rf"(line\.)?{_NAME}", "an OpenDSS line (name or Line.name; letters, digits, _ - only)"),
    "path": (rf"{_PART}(/{_PART})+", "a file inside the feeder root (folder/file, no leading / or ..; "
                                     "letters, digits, _ - . only)"),
}


def dss_name(where: str, value, form: str = "name") -> str:
    """``value`` checked against one of :data:`DSS_FORMS`; names come back lower case, paths as written."""
    pattern, kind = DSS_FORMS[form]
    text = str(value) if isinstance(value, (str, int)) and not isinstance(value, bool) else None
    if text is None or not re.fullmatch(pattern, text, re.ASCII | re.IGNORECASE):
        raise SpecError(f"{where}: {value!r} is not {kind}")
    return text if form == "path" else text.lower()


@dataclass(frozen=True)
class LoadSpec:
    name: str  # OpenDSS load name (lower case)
    kw: float | None = None  # rated kW; None = the stock value. Overrides scale kW and kvar together.
    weight: float = 1.0  # priority weight in the objective


@dataclass(frozen=True)
class BreakerSpec:
    name: str
    loads: tuple[LoadSpec, ...] = ()  # empty with `line`: every load in the section behind it
    line: str | None = None  # reuse this existing line as the breaker; None = insert a new switch
    weight: float = 1.0  # priority weight of the loads behind it (a load's own weight wins)


@dataclass(frozen=True)
class DERSpec:
    name: str
    bus: str
    kw: float
    kva: float
    phases: int = 3
    mode: str = "pq"  # grid_forming units may be an island's voltage reference


@dataclass(frozen=True)
class MicrogridSpec:
    name: str
    breakers: tuple[BreakerSpec, ...]
    ders: tuple[str, ...]


@dataclass(frozen=True)
class LimitsSpec:
    voltage_pu: tuple[float, float] = (0.95, 1.05)
    line_rating: str = "normal"
    transformer_rating: str = "normal"
    der_tolerance: float = 1e-5  # relative slack on DER capacity checks (solver noise)
    # per_phase: every phase current of a DER within its rated current (kVA / phases at nominal voltage),
    # as an inverter's current limit trips; total: three-phase kVA only (the unbalance is unchecked)
    der_rating: str = "per_phase"


@dataclass(frozen=True)
class ControlsSpec:
    """Voltage-control devices during the restoration (their controllers are off either way)."""

    regulator_taps: str = "base_case"  # base_case: taps where the substation-fed base case left them
    capacitors: str = "base_case"  # base_case | open | closed


@dataclass(frozen=True)
class FeederSpec:
    name: str
    master: str  # relative to the feeder cache root, e.g. 13Bus/IEEE13Nodeckt.dss
    outage: tuple[str, ...]  # elements opened at terminal 1 to lose the substation
    microgrids: tuple[MicrogridSpec, ...]
    ders: tuple[DERSpec, ...]
    coupling: str = "networked"
    ties: tuple[str, ...] = ()  # closed when networked, open when isolated
    limits: LimitsSpec = field(default_factory=LimitsSpec)
    controls: ControlsSpec = field(default_factory=ControlsSpec)
    bus_coords: str | None = None  # relative to the feeder cache root; None = what the master loads
    # constant_power: restored loads draw their rated kW/kvar (the paper's power balance, eq. 2b);
    # stock: keep each load's own OpenDSS model (voltage-dependent loads draw less when voltage sags)
    load_model: str = "constant_power"
    description: str = ""
    source: str = "spec"  # file the spec came from, for error messages

    @property
    def breakers(self) -> tuple[BreakerSpec, ...]:
        return tuple(b for mg in self.microgrids for b in mg.breakers)

    @property
    def feeder_dir(self) -> str:
        return self.master.split("/")[0]

    def with_coupling(self, coupling: str) -> "FeederSpec":
        if coupling not in COUPLING_MODES:
            raise SpecError(f"{self.source}: coupling: '{coupling}' is not one of {list(COUPLING_MODES)}")
        return dataclasses.replace(self, coupling=coupling)

    def with_der_rating(self, der_rating: str) -> "FeederSpec":
        if der_rating not in DER_RATINGS:
            raise SpecError(f"{self.source}: limits.der_rating: '{der_rating}' is not one of {list(DER_RATINGS)}")
        return dataclasses.replace(self, limits=dataclasses.replace(self.limits, der_rating=der_rating))

    def with_weights(self, weights: str) -> "FeederSpec":
        """``spec``: the priority weights as written; ``uniform``: every load weighs 1 (unweighted objective)."""
        if _choice("weights", weights, WEIGHT_MODES) == "spec":
            return self

        def one(b: BreakerSpec) -> BreakerSpec:
            loads = tuple(dataclasses.replace(ld, weight=1.0) for ld in b.loads)
            return dataclasses.replace(b, weight=1.0, loads=loads)

        return dataclasses.replace(self, microgrids=tuple(
            dataclasses.replace(mg, breakers=tuple(one(b) for b in mg.breakers)) for mg in self.microgrids))


def _keys(where: str, data, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(data).__name__}")
    unknown = set(data) - allowed
    if unknown:
        raise SpecError(f"{where}: unknown key '{sorted(unknown)[0]}' (allowed: {sorted(allowed)})")
    missing = required - set(data)
    if missing:
        raise SpecError(f"{where}: missing key '{sorted(missing)[0]}'")
    return data


# Upper bounds of a spec's numbers: far above any real feeder, far below where float arithmetic degrades.
MAX_KW = 1e7  # a DER's or load's kW / kVA (10 GW)
MAX_WEIGHT = 1e6  # a priority weight
MAX_VOLTAGE_PU = 2.0  # a voltage band limit
MAX_DER_TOLERANCE = 0.01  # relative slack on DER capacity (solver noise, not a licence to overload)


def _number(where: str, value, positive: bool = False, nonzero: bool = False, high: float = MAX_KW) -> float:
    """A finite number in [0, high] (``positive``) or (0, high] (``nonzero``); NaN and inf are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(f"{where}: must be a finite number, got {value!r}")
    if nonzero and not value > 0:
        raise SpecError(f"{where}: must be > 0, got {value!r}")
    if positive and not value >= 0:
        raise SpecError(f"{where}: must be >= 0, got {value!r}")
    if not value <= high:
        raise SpecError(f"{where}: must be at most {high:g}, got {value!r}")
    return float(value)


def _text(where: str, value) -> str:
    if value is not None and not isinstance(value, str):
        raise SpecError(f"{where}: expected text, got {type(value).__name__}")
    return value or ""


def _choice(where: str, value, choices) -> str:
    if value not in choices:
        raise SpecError(f"{where}: '{value}' is not one of {list(choices)}")
    return value


def _name_list(where: str, value, form: str = "name") -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise SpecError(f"{where}: expected a list of names")
    return tuple(dss_name(f"{where}[{i}]", v, form) for i, v in enumerate(value))


def _load(where: str, data, default_weight: float) -> LoadSpec:
    if not isinstance(data, dict):
        return LoadSpec(dss_name(where, data), None, default_weight)
    _keys(where, data, {"name", "kw", "weight"}, {"name"})
    kw = None if data.get("kw") is None else _number(f"{where}.kw", data["kw"], nonzero=True)
    weight = _number(f"{where}.weight", data.get("weight", default_weight), positive=True, high=MAX_WEIGHT)
    return LoadSpec(dss_name(f"{where}.name", data["name"]), kw, weight)


def _breaker(where: str, data) -> BreakerSpec:
    _keys(where, data, {"name", "loads", "line", "weight"}, {"name"})
    weight = _number(f"{where}.weight", data.get("weight", 1.0), positive=True, high=MAX_WEIGHT)
    loads = data.get("loads") or []
    if not isinstance(loads, list):
        raise SpecError(f"{where}.loads: expected a list")
    if not loads and not data.get("line"):
        raise SpecError(f"{where}.loads: a new switch needs at least one load")
    line = data.get("line")
    return BreakerSpec(
        name=dss_name(f"{where}.name", data["name"]),
        loads=tuple(_load(f"{where}.loads[{i}]", ld, weight) for i, ld in enumerate(loads)),
        line=None if line is None else dss_name(f"{where}.line", line, "line"),
        weight=weight,
    )


def _der(where: str, data) -> DERSpec:
    _keys(where, data, {"name", "bus", "kw", "kva", "phases", "mode"}, {"name", "bus", "kw"})
    kw = _number(f"{where}.kw", data["kw"], nonzero=True)
    kva = _number(f"{where}.kva", data.get("kva", kw), nonzero=True)
    if kva < kw:
        raise SpecError(f"{where}.kva: {kva} is below kw {kw}")
    phases = data.get("phases", 3)
    if isinstance(phases, bool) or phases not in (1, 2, 3):
        raise SpecError(f"{where}.phases: expected 1, 2 or 3, got {phases!r}")
    mode = _choice(f"{where}.mode", data.get("mode", "pq"), DER_MODES)
    if mode == "grid_forming" and phases != 3:
        raise SpecError(f"{where}.mode: a grid-forming DER must be three-phase")
    return DERSpec(dss_name(f"{where}.name", data["name"]), dss_name(f"{where}.bus", data["bus"], "bus"),
                   kw, kva, int(phases), mode)


def _limits(source: str, data) -> LimitsSpec:
    limits_data = _keys(f"{source}: limits", data or {},
                        {"voltage_pu", "line_rating", "transformer_rating", "der_tolerance", "der_rating"})
    band = limits_data.get("voltage_pu", [0.95, 1.05])
    if not (isinstance(band, list) and len(band) == 2):
        raise SpecError(f"{source}: limits.voltage_pu: expected [min, max]")
    vmin, vmax = (_number(f"{source}: limits.voltage_pu[{i}]", v, positive=True, high=MAX_VOLTAGE_PU)
                  for i, v in enumerate(band))
    if not vmin < vmax:
        raise SpecError(f"{source}: limits.voltage_pu: min {vmin} must be below max {vmax}")
    return LimitsSpec(
        voltage_pu=(vmin, vmax),
        line_rating=_choice(f"{source}: limits.line_rating", limits_data.get("line_rating", "normal"), RATING_MODES),
        transformer_rating=_choice(f"{source}: limits.transformer_rating",
                                   limits_data.get("transformer_rating", "normal"), RATING_MODES),
        der_tolerance=_number(f"{source}: limits.der_tolerance", limits_data.get("der_tolerance", 1e-5), True,
                              high=MAX_DER_TOLERANCE),
        der_rating=_choice(f"{source}: limits.der_rating", limits_data.get("der_rating", "per_phase"), DER_RATINGS),
    )


def _controls(source: str, data) -> ControlsSpec:
    controls_data = _keys(f"{source}: controls", data or {}, {"regulator_taps", "capacitors"})
    return ControlsSpec(
        regulator_taps=_choice(f"{source}: controls.regulator_taps",
                               controls_data.get("regulator_taps", "base_case"), REGULATOR_TAPS),
        capacitors=_choice(f"{source}: controls.capacitors", controls_data.get("capacitors", "base_case"),
                           CAPACITOR_STATES),
    )


def _ders(source: str, data) -> tuple[DERSpec, ...]:
    if not isinstance(data, list) or not data:
        raise SpecError(f"{source}: ders: expected a non-empty list")
    ders = tuple(_der(f"{source}: ders[{i}]", d) for i, d in enumerate(data))
    seen = set()
    for i, d in enumerate(ders):
        if d.name in seen:
            raise SpecError(f"{source}: ders[{i}].name: DER '{d.name}' is defined twice")
        seen.add(d.name)
    return ders


def _microgrids(source: str, data, ders: tuple[DERSpec, ...]) -> tuple[MicrogridSpec, ...]:
    """Microgrids, each breaker, load and DER in exactly one, each with a grid-forming DER."""
    if not isinstance(data, list) or not data:
        raise SpecError(f"{source}: microgrids: expected a non-empty list")
    der_mode = {d.name: d.mode for d in ders}
    microgrids, owner, der_owner, load_owner = [], {}, {}, {}
    for i, mg in enumerate(data):
        where = f"{source}: microgrids[{i}]"
        _keys(where, mg, {"name", "breakers", "ders"}, {"name", "breakers"})
        name = dss_name(f"{where}.name", mg["name"])
        if name in (m.name for m in microgrids):
            raise SpecError(f"{where}.name: microgrid '{name}' is defined twice")
        if not isinstance(mg["breakers"], list) or not mg["breakers"]:
            raise SpecError(f"{where}.breakers: expected a non-empty list")
        breakers = tuple(_breaker(f"{where}.breakers[{j}]", b) for j, b in enumerate(mg["breakers"]))
        for j, b in enumerate(breakers):
            if b.name in owner:
                raise SpecError(f"{where}.breakers[{j}].name: breaker '{b.name}' is already in microgrid '{owner[b.name]}'")
            owner[b.name] = name
            for k, ld in enumerate(b.loads):
                if ld.name in load_owner:
                    raise SpecError(f"{where}.breakers[{j}].loads[{k}]: load '{ld.name}' is already behind breaker "
                                    f"'{load_owner[ld.name]}'")
                load_owner[ld.name] = b.name
        mg_ders = _name_list(f"{where}.ders", mg.get("ders"))
        for d in mg_ders:
            if d not in der_mode:
                raise SpecError(f"{where}.ders: unknown DER '{d}'")
            if d in der_owner:
                raise SpecError(f"{where}.ders: DER '{d}' is already in microgrid '{der_owner[d]}'")
            der_owner[d] = name
        if "grid_forming" not in (der_mode[d] for d in mg_ders):
            raise SpecError(f"{where}.ders: microgrid '{name}' has no grid-forming DER (mode: grid_forming)")
        microgrids.append(MicrogridSpec(name, breakers, mg_ders))
    for i, d in enumerate(ders):
        if d.name not in der_owner:
            raise SpecError(f"{source}: ders[{i}]: DER '{d.name}' is in no microgrid (list it in a microgrid's ders)")
    return tuple(microgrids)


def _check_switched_once(source: str, outage, ties, microgrids, ders) -> None:
    """Each switched OpenDSS element once: an outage element that is also a tie, a line that is two breakers,
    or a new switch named like a grid-forming link would make switches alias each other."""
    elements = [(f"outage[{i}]", e) for i, e in enumerate(outage)]
    elements += [(f"coupling.ties[{i}]", e) for i, e in enumerate(ties)]
    elements += [(f"microgrids[{i}].breakers[{j}].{'line' if b.line else 'name'}",
                  "line." + (b.line or b.name).removeprefix("line."))
                 for i, m in enumerate(microgrids) for j, b in enumerate(m.breakers)]
    elements += [(f"ders[{i}].name", f"line.{d.name}_gfm") for i, d in enumerate(ders) if d.mode == "grid_forming"]
    first = {}
    for key, element in elements:
        if element in first:
            raise SpecError(f"{source}: {key}: element '{element}' is also {first[element]}")
        first[element] = key


def parse_spec(data, source: str = "spec") -> FeederSpec:
    top = {"name", "master", "outage", "coupling", "limits", "microgrids", "ders", "description", "load_model", "controls",
           "bus_coords"}
    _keys(source, data, top, {"name", "master", "outage", "microgrids", "ders"})
    coupling = data.get("coupling") or {}
    _keys(f"{source}: coupling", coupling, {"mode", "ties"})
    mode = _choice(f"{source}: coupling.mode", coupling.get("mode", "networked"), COUPLING_MODES)
    bus_coords = data.get("bus_coords")
    bus_coords = None if bus_coords is None else dss_name(f"{source}: bus_coords", bus_coords, "path")
    ders = _ders(source, data["ders"])
    microgrids = _microgrids(source, data["microgrids"], ders)
    outage = _name_list(f"{source}: outage", data["outage"], "element")
    ties = _name_list(f"{source}: coupling.ties", coupling.get("ties"), "element")
    _check_switched_once(source, outage, ties, microgrids, ders)
    return FeederSpec(
        name=dss_name(f"{source}: name", data["name"]),
        master=dss_name(f"{source}: master", data["master"], "path"),
        outage=outage,
        microgrids=microgrids,
        ders=ders,
        coupling=mode,
        ties=ties,
        limits=_limits(source, data.get("limits")),
        controls=_controls(source, data.get("controls")),
        bus_coords=bus_coords,
        load_model=_choice(f"{source}: load_model", data.get("load_model", "constant_power"), LOAD_MODELS),
        description=_text(f"{source}: description", data.get("description")),
        source=source,
    )


def spec_path(name_or_path: str | Path) -> Path:
    """A bundled spec by name (``ieee13``) or any YAML file path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        return p
    return Path(str(resources.files("marl_restore.feeders").joinpath(f"{name_or_path}.yaml")))


def load_spec(name_or_path: str | Path) -> FeederSpec:
    path = spec_path(name_or_path)
    if not path.is_file():
        raise SpecError(f"feeder spec not found: {path}")
    try:
        data = load_yaml(path)
    except OSError as exc:
        raise SpecError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnreadableFile as exc:
        raise SpecError(str(exc)) from None
    return parse_spec(data, source=str(path))
