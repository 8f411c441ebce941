# IEEE 13-node feeder as two networked microgrids (Vu et al., Sec. III-A).
#
# Outage: the substation is lost; Line.650632 (regulator RG60 to bus 632) is opened at the
# feeder head, so the regulators and Sub transformer are out of the restored network.
# MG1 is the 632 side (loads 646, 645, 634, 670), MG2 the 671 side (611, 652, 671, 692, 675),
# tied by Line.670671: closed when networked (one island, one shared power budget), open when
# isolated (two islands, each with its own grid-forming unit).
#
# DERs (2600 kW of PV, as in the paper): pv1 1000 kW at 632 (the MG1 hub), pv2 1000 kW at 680
# (the MG2 lateral end, the stock feeder's spare bay), pv3 600 kW at 675 (MG2's large
# capacitor bus). Inverters are sized at 1.2 kVA per kW so they can supply the feeder's
# reactive demand. pv1 and pv2 are grid-forming: each island's largest grid-forming unit is its
# voltage reference, the others share the island's demand in proportion to their kW rating
# (steady-state droop sharing).
#
# Loads: one new breaker per aggregated load, inserted between the load's bus and the load.
# Rated kW are the paper's; load 671 is 1150 kW in the paper against 1155 kW stock, so the spec
# overrides it (kW and kvar scaled together).
#
# Priorities (the rule of the generated cases, applied by hand): in each microgrid the breaker
# section holding its largest three-phase service (a bus whose loads take all three phases:
# hospitals, water and wastewater pumping and emergency services are supplied that way) is critical
# and weighs 10 in the objective, every other load 1. MG1's three-phase services are 634 (400 kW)
# and 670 (200 kW), MG2's 671 (1150 kW) and 675 (843 kW): cb634 and cb671 are critical, 1550 kW of
# the 3461 kW behind breakers (44.8 %: this small feeder's two largest loads).
# `feeder.weights=uniform` weighs every load 1 (the paper's unweighted figures).
#
# Limits: 0.95-1.05 pu on every energized node (ANSI C84.1 range A), line ampacity at normal
# rating. Transformers are held to their emergency rating (150 % of nameplate in the stock
# data): XFM1 (633-634, 500 kVA) carries phase A of load 634 at about 116 % of its per-phase
# nameplate, and a restoration switching plan runs at emergency ratings for its duration.
# Load model: every restored load draws its rated kW/kvar (constant power). This is the paper's
# power balance (rated restored load plus losses within DER capacity); the stock ZIP models
# would let voltage-dependent loads (646, 652 constant Z; 611, 692 constant I) under-draw when
# voltage sags, which a restoration plan cannot count on (cold-load pickup runs above rated).
name: ieee13
load_model: constant_power
description: IEEE 13-node feeder, two networked microgrids, 9 breakers, 2600 kW PV
master: 13Bus/IEEE13Nodeckt.dss
outage: [Line.650632]
coupling:
  mode: networked
  ties: [Line.670671]
limits:
  voltage_pu: [0.95, 1.05]
  line_rating: normal
  transformer_rating: emergency
ders:
  - {name: pv1, bus: "632", phases: 3, kw: 1000, kva: 1200, mode: grid_forming}
  - {name: pv2, bus: "680", phases: 3, kw: 1000, kva: 1200, mode: grid_forming}
  - {name: pv3, bus: "675", phases: 3, kw: 600, kva: 720, mode: pq}
microgrids:
  - name: mg1
    ders: [pv1]
    breakers:
      - {name: cb646, loads: ["646"]}
      - {name: cb645, loads: ["645"]}
      - {name: cb634, weight: 10, loads: [634a, 634b, 634c]}  # critical
      - {name: cb670, loads: [670a, 670b, 670c]}
  - name: mg2
    ders: [pv2, pv3]
    breakers:
      - {name: cb611, loads: ["611"]}
      - {name: cb652, loads: ["652"]}
      - {name: cb671, weight: 10, loads: [{name: "671", kw: 1150}]}  # critical
      - {name: cb692, loads: ["692"]}
      - {name: cb675, loads: [675a, 675b, 675c]}
