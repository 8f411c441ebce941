"""The engineering plans the partition tool turns into the committed networked-microgrid specs: what a
utility engineer decides (which part of the feeder is restored, how many microgrids and breakers, how
much DER), with the rationale written into each spec's comments. Edit a plan here, then rerun
``python -m marl_restore.cases <name> --write``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class MicrogridPlan:
    name: str
    boundary: str  # element whose downstream side is this microgrid (the head element, or a tie)
    breakers: int


@dataclass(frozen=True)
class CasePlan:
    name: str
    description: str
    master: str
    head: str  # opened at the outage; the restored region is behind it
    der_kw: float
    microgrids: tuple[MicrogridPlan, ...] = ()  # explicit boundaries, or:
    n_microgrids: int = 0  # balanced partition into this many microgrids
    breakers: int = 0  # with that breaker budget in total
    min_lateral_kw: float = 0.0
    kva_per_kw: float = 1.2
    der_step_kw: float = 10.0
    core_headroom: float = 1.25  # a unit carries its core alone with this margin on kW and worst-phase current
    critical_weight: float = 1.0  # weight of each microgrid's critical section (1: no priorities)
    bus_coords: str | None = None
    load_model: str = "constant_power"
    controls: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)
    rationale: str = ""


RATIONALE_123 = """
IEEE 123-node feeder as five networked microgrids (Vu et al., Sec. III-B: 26 breakers split
10/5/3/3/5, 5 DERs, 2400 kW).

Outage: the substation and the feeder head are lost (a fault upstream of bus 13); Line.L10
(8-13) is opened, so buses 149-12 (300 kW: loads S1a-S12b) are outside every microgrid.
Microgrids follow the feeder's own sectionalizing switches: mg1 is the regulator-4 zone behind
Sw4 (67-100), mg2 the zone behind Sw3 (35-51), mg3 the zone at buses 13-18 (19-33 and the 34
lateral), mg4 the zone behind Sw5 (101-114), mg5 the zone behind Sw2 (52-66). The switches
Sw2-Sw5 are the ties: closed when networked (one island, a shared power budget), open when
isolated (each microgrid on its own DER).

Breakers are the feeder's lines where a utility puts reclosers and sectionalizers: the head of
every lateral leaving a microgrid core, then backbone sectionalizers that split the heaviest
section. Each breaker switches every load in the section behind it. The mg5 core (152-60) joins
its two ties, so its three directly connected loads (S52a, S53a, S60a: 100 kW, all on phase a)
are behind no breaker: they come on with pv5 at the first step (always on).

DERs: one three-phase grid-forming inverter per microgrid on its core, at the bus closest to the
microgrid's load (load-weighted line length), rated 1.2 kVA per kW for the feeder's reactive
demand (load power factor about 0.89); 2400 kW in total. Each unit first covers its core alone
(isolated post-outage output and worst-phase current, 25 % headroom: pv5 carries 100 kW on one
phase), the rest is shared in proportion to controllable load. In a networked island the largest
unit is the voltage reference and the others share demand in proportion to kW.

Controls: the line regulators inside the microgrids (reg3 at bus 25, reg4 at bus 160) are locked
at neutral tap. Their controls are set for flow from the substation; fed from inverters
downstream they would see reverse power and run to a tap limit, so restoration practice blocks
them. The four fixed capacitors (C83 600 kvar,
C88a/C90b/C92c 50 kvar) stay in service. Loads draw their rated kW/kvar (constant power, the
paper's power balance, as in ieee13). Limits: 0.95-1.05 pu (ANSI C84.1 range A) on every
energized node, line ampacity at normal rating.
"""

RATIONALE_8500 = """
IEEE 8500-node feeder as ten networked microgrids (Vu et al., Sec. III-C: 77 breakers, PV
totalling 2400 kW).

Outage: the substation is lost and the restoration covers the regulator-2 zone, everything behind
the existing three-phase switch 2002200004991174_sw (opened at the outage; upstream stays dark).
Microgrids: the zone's existing three-phase switches are kept as boundaries where both sides carry
at least half of a balanced microgrid's load (v9111, l9191, ln4625713, ln4625680; ln4641075 and
ln4625876 would leave zones too small), then the heaviest part is split at the three-phase
backbone line that best halves it until there are ten. Every boundary is a tie, closed when
networked and open when isolated. Each microgrid's core is the backbone path joining its ties.

Breakers are primary lines where a utility puts fuses, reclosers and sectionalizers (an existing
switch or fuse on the same branch-free stretch is used when there is one): the head of every
lateral of 15 kW or more leaving a core (smaller laterals stay fused, not switched), then
sectionalizers splitting the heaviest section until the 77 breakers are placed. Each breaker
switches every service transformer (and its customers) in the section behind it. Service
transformers hanging directly on a core, and unswitched laterals, are behind no breaker: they come
on with the microgrid's DER at the first step (always on) and draw on its budget.

DERs: one three-phase grid-forming PV inverter per microgrid on its core, at the bus closest to
its load (load-weighted line length), at 1.2 kVA per kW, 2400 kW in total. Each unit first covers
its core alone (the isolated post-outage output and worst-phase current with 25 % headroom: the
split-phase residential cores are far from balanced), the rest is shared in proportion to
controllable load. The largest unit in an island is the voltage reference; the others share
demand in proportion to kW.

Controls: the regulator-2 bank (the only regulator in the zone) is locked at neutral tap (its
controls are set for flow from the substation and would run away on reverse power fed from
downstream inverters). Capacitor banks are open: their controls trip on the loss of voltage,
and a 300-900 kvar bank alone in a 300 kW island would push its inverter into absorbing more
reactive power than it can. Loads draw their rated kW/kvar (constant power, as in ieee13).
Limits: 0.95-1.05 pu on every energized node, primary and secondary (ANSI C84.1 range A); lines at
normal ampacity; service transformers at their emergency rating (150 % of nameplate, as in the
stock data) for the duration of the restoration.
"""

PLANS = {
    "ieee123": CasePlan(
        name="ieee123",
        description="IEEE 123-node feeder, five networked microgrids, 26 breakers, 2400 kW DER",
        master="123Bus/IEEE123Master.dss",
        bus_coords="123Bus/BusCoords.dat",
        head="line.l10",
        der_kw=2400,
        microgrids=(MicrogridPlan("mg1", "line.sw4", 10), MicrogridPlan("mg2", "line.sw3", 5),
                    MicrogridPlan("mg3", "line.l10", 3), MicrogridPlan("mg4", "line.sw5", 3),
                    MicrogridPlan("mg5", "line.sw2", 5)),
        controls={"regulator_taps": "neutral", "capacitors": "base_case"},
        limits={"voltage_pu": "[0.95, 1.05]", "line_rating": "normal", "transformer_rating": "normal"},
        critical_weight=10,
        rationale=RATIONALE_123,
    ),
    "ieee8500": CasePlan(
        name="ieee8500",
        description="IEEE 8500-node feeder, ten networked microgrids, 77 breakers, 2400 kW PV",
        master="8500-Node/Master.dss",
        head="line.2002200004991174_sw",
        der_kw=2400,
        n_microgrids=10,
        breakers=77,
        min_lateral_kw=15.0,
        controls={"regulator_taps": "neutral", "capacitors": "open"},
        limits={"voltage_pu": "[0.95, 1.05]", "line_rating": "normal", "transformer_rating": "emergency"},
        critical_weight=10,
        rationale=RATIONALE_8500,
    ),
}
