"""What the partition tool decides for a plan: the microgrids (buses, core, DER, breakers, ties) of a
case, before it is written as a spec."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .plans import CasePlan
from .topology import Topology


@dataclass
class Breaker:
    element: str
    child: str  # first bus behind it
    kw: float = 0.0
    n_loads: int = 0
    note: str = ""
    service: tuple[float, str] = (0.0, "")  # largest three-phase service in the section: (kW, bus)
    weight: float = 1.0


@dataclass
class Microgrid:
    name: str
    root: str
    buses: set[str]
    core: set[str] = field(default_factory=set)
    der_bus: str = ""
    der_kw: float = 0.0
    budget: int = 0
    breakers: list[Breaker] = field(default_factory=list)
    ties: list[str] = field(default_factory=list)
    core_kw: float = 0.0  # load on the core (behind no breaker: always on)

    @property
    def controllable_kw(self) -> float:
        return sum(b.kw for b in self.breakers)


@dataclass
class Case:
    plan: CasePlan
    topo: Topology
    microgrids: list[Microgrid]
    ties: list[str]
    region_kw: float
    services: bool = False  # the region has three-phase services (else: critical = largest section)

    @property
    def critical_kw(self) -> float:
        return math.fsum(b.kw for mg in self.microgrids for b in mg.breakers if b.weight > 1)
