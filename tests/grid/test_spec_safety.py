"""Spec names reach OpenDSS command lines: anything but OpenDSS's name characters is refused at parse time,
and so are specs that parse but describe no usable case. Every refusal is one line naming file and key."""

import subprocess
import sys

import pytest
import yaml

from marl_restore.grid import SpecError, load_spec, parse_spec
from marl_restore.grid.spec import spec_path

SOURCE = "feeders/x.yaml"
BASE = yaml.safe_load(spec_path("ieee13").read_text())


def variant(edit) -> dict:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    edit(data)
    return data


def refusal(edit) -> str:
    with pytest.raises(SpecError) as info:
        parse_spec(variant(edit), source=SOURCE)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{SOURCE}: ")
    return message[len(SOURCE) + 2:]


def test_property_smuggled_in_a_der_name_is_refused_before_any_engine(tmp_path):
    data = variant(lambda d: d["ders"][2].update(name="pv3 kW=5000"))
    data["microgrids"][1]["ders"] = ["pv2", "pv3 kW=5000"]
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SpecError) as info:
        load_spec(path)  # parsing alone: no OpenDSS engine exists yet
    message = f"{path}: ders[2].name: 'pv3 kW=5000' is not an OpenDSS name (letters, digits, _ - only)"
    assert str(info.value) == message
    proc = subprocess.run([sys.executable, "-m", "marl_restore", "task=optimum", f"feeder.spec={path}",
                           f"hydra.run.dir={tmp_path}/run"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2 and proc.stderr.splitlines() == [f"error: {message}"]


def at(*keys):
    """Setter of one value deep in the spec."""
    def put(data, value):
        for k in keys[:-1]:
            data = data[k]
        data[keys[-1]] = value
    return put


# key as named in the message -> (setter, a good value, where the bad text goes into it)
PLACES = {
    "name": (at("name"), "ieee13"),
    "master": (at("master"), "13Bus/IEEE13Nodeckt.dss"),
    "bus_coords": (at("bus_coords"), "13Bus/IEEE13Node_BusXY.csv"),
    "outage[0]": (at("outage", 0), "Line.650632"),
    "coupling.ties[0]": (at("coupling", "ties", 0), "Line.670671"),
    "ders[2].name": (at("ders", 2, "name"), "pv3"),
    "ders[0].bus": (at("ders", 0, "bus"), "632.1.2.3"),
    "microgrids[1].name": (at("microgrids", 1, "name"), "mg2"),
    "microgrids[1].ders[0]": (at("microgrids", 1, "ders", 0), "pv2"),
    "microgrids[0].breakers[0].name": (at("microgrids", 0, "breakers", 0, "name"), "cb646"),
    "microgrids[0].breakers[0].line": (at("microgrids", 0, "breakers", 0, "line"), "Line.632645"),
    "microgrids[0].breakers[2].loads[1]": (at("microgrids", 0, "breakers", 2, "loads", 1), "634b"),
    "microgrids[1].breakers[2].loads[0].name": (at("microgrids", 1, "breakers", 2, "loads", 0, "name"), "671"),
}
BAD_TEXT = {
    "space": " ", "single quote": "'", "double quote": '"', "equals": "=", "bang comment": "!",
    "semicolon": ";", "slash comment": "//", "brackets": "[1]", "parentheses": "(1)", "braces": "{1}",
    "comma": ",", "variable": "@", "pipe": "|", "escape": "\x1b", "newline": "\n", "tab": "\t", "nul": "\x00",
    "non-ascii": "é",
}


@pytest.mark.parametrize("bad", sorted(BAD_TEXT))
@pytest.mark.parametrize("key", sorted(PLACES))
def test_every_name_refuses_every_command_character(key, bad):
    put, good = PLACES[key]
    parse_spec(variant(lambda d: put(d, good)), source=SOURCE)  # the good value parses
    value = good[:3] + BAD_TEXT[bad] + good[3:]
    assert refusal(lambda d: put(d, value)).startswith(f"{key}: {value!r} is not ")


@pytest.mark.parametrize("key", sorted(PLACES))
@pytest.mark.parametrize("value", ["", None, True, ["a"], 632.5], ids=["empty", "null", "bool", "list", "float"])
def test_every_name_refuses_empty_and_non_text(key, value):
    put, _ = PLACES[key]
    if value is None and key in ("bus_coords", "microgrids[0].breakers[0].line"):
        parse_spec(variant(lambda d: put(d, value)), source=SOURCE)  # optional keys: null is absent
        return
    assert refusal(lambda d: put(d, value)).startswith(f"{key}: {value!r} is not ")


FORM_CASES = {
    "bus with a named node": (at("ders", 0, "bus"), "632.a", "ders[0].bus: '632.a' is not an OpenDSS bus"),
    "dotted DER name": (at("ders", 0, "name"), "pv.1", "ders[0].name: 'pv.1' is not an OpenDSS name"),
    "element without class": (at("outage", 0), "650632",
                              "outage[0]: '650632' is not an OpenDSS element (Class.name such as Line.sw1"),
    "breaker on a transformer": (at("microgrids", 0, "breakers", 0, "line"), "transformer.xfm1",
                                 "microgrids[0].breakers[0].line: 'transformer.xfm1' is not an OpenDSS line"),
    "absolute master": (at("master"), "/etc/13Bus/x.dss", "master: '/etc/13Bus/x.dss' is not a file inside"),
    "master leaving the root": (at("master"), "13Bus/../../x.dss", "master: '13Bus/../../x.dss' is not a file"),
    "master up front": (at("master"), "../13Bus/x.dss", "master: '../13Bus/x.dss' is not a file"),
    "master without a folder": (at("master"), "IEEE13Nodeckt.dss", "master: 'IEEE13Nodeckt.dss' is not a file"),
    "backslash path": (at("bus_coords"), "13Bus\\xy.csv", "bus_coords: '13Bus\\\\xy.csv' is not a file"),
    "dot folder": (at("bus_coords"), "./13Bus/xy.csv", "bus_coords: './13Bus/xy.csv' is not a file"),
}


@pytest.mark.parametrize("case", sorted(FORM_CASES))
def test_names_have_their_opendss_form(case):
    put, value, expected = FORM_CASES[case]
    assert refusal(lambda d: put(d, value)).startswith(expected)


def test_good_forms_parse_to_lower_case_names_and_paths_as_written():
    spec = parse_spec(variant(lambda d: (d["ders"][0].update(name="PV-1_a", bus="632.1.2.3"),
                                         d["microgrids"][0].update(ders=["pv-1_A"]),
                                         d["coupling"].update(ties=["LINE.670671"]))), source=SOURCE)
    assert (spec.ders[0].name, spec.ders[0].bus, spec.ties) == ("pv-1_a", "632.1.2.3", ("line.670671",))
    assert spec.master == "13Bus/IEEE13Nodeckt.dss"


def move_der(d, der, to):
    for mg in d["microgrids"]:
        mg["ders"] = [x for x in mg.get("ders", []) if x != der]
    d["microgrids"][to]["ders"].append(der)


SILENT_CASES = {
    "DER without capacity": (lambda d: d["ders"][0].update(kw=0), "ders[0].kw: must be > 0, got 0"),
    "DER without apparent power": (lambda d: d["ders"][1].update(kva=0), "ders[1].kva: must be > 0, got 0"),
    "load overridden to nothing": (lambda d: d["microgrids"][1]["breakers"][2]["loads"][0].update(kw=0),
                                   "microgrids[1].breakers[2].loads[0].kw: must be > 0, got 0"),
    "DER in no microgrid": (lambda d: d["microgrids"][1].update(ders=["pv2"]),
                            "ders[2]: DER 'pv3' is in no microgrid (list it in a microgrid's ders)"),
    "microgrid without grid-forming DER": (lambda d: move_der(d, "pv2", 0),
                                           "microgrids[1].ders: microgrid 'mg2' has no grid-forming DER"),
    "microgrid without DERs": (lambda d: (d["microgrids"][1].pop("ders"), d["microgrids"][0]["ders"].extend(
        ["pv2", "pv3"])), "microgrids[1].ders: microgrid 'mg2' has no grid-forming DER"),
    "tie that is the outage": (lambda d: d["coupling"].update(ties=["Line.650632"]),
                               "coupling.ties[0]: element 'line.650632' is also outage[0]"),
    "tie listed twice": (lambda d: d["coupling"].update(ties=["Line.670671", "line.670671"]),
                         "coupling.ties[1]: element 'line.670671' is also coupling.ties[0]"),
    "breaker on the tie": (lambda d: d["microgrids"][0]["breakers"][0].update(line="670671"),
                           "microgrids[0].breakers[0].line: element 'line.670671' is also coupling.ties[0]"),
    "breaker on the outage": (lambda d: d["microgrids"][1]["breakers"][0].update(line="Line.650632"),
                              "microgrids[1].breakers[0].line: element 'line.650632' is also outage[0]"),
    "two breakers on one line": (lambda d: [b.update(line="632645") for b in d["microgrids"][0]["breakers"][:2]],
                                 "microgrids[0].breakers[1].line: element 'line.632645' is also "
                                 "microgrids[0].breakers[0].line"),
    "new switch named like a grid-forming link": (
        lambda d: d["microgrids"][0]["breakers"][0].update(name="pv1_gfm"),
        "ders[0].name: element 'line.pv1_gfm' is also microgrids[0].breakers[0].name"),
    "load twice behind one breaker": (lambda d: d["microgrids"][0]["breakers"][2].update(loads=["634a", "634A"]),
                                      "microgrids[0].breakers[2].loads[1]: load '634a' is already behind breaker "
                                      "'cb634'"),
    "load behind two breakers": (lambda d: d["microgrids"][1]["breakers"][0].update(loads=["646"]),
                                 "microgrids[1].breakers[0].loads[0]: load '646' is already behind breaker 'cb646'"),
    "breaker twice": (lambda d: d["microgrids"][1]["breakers"].append({"name": "CB646", "loads": ["646"]}),
                      "microgrids[1].breakers[5].name: breaker 'cb646' is already in microgrid 'mg1'"),
    "microgrid twice": (lambda d: d["microgrids"][1].update(name="MG1"),
                        "microgrids[1].name: microgrid 'mg1' is defined twice"),
    "DER twice": (lambda d: d["ders"][1].update(name="pv1"), "ders[1].name: DER 'pv1' is defined twice"),
    "boolean phases": (lambda d: d["ders"][0].update(phases=True), "ders[0].phases: expected 1, 2 or 3, got True"),
}


@pytest.mark.parametrize("case", sorted(SILENT_CASES))
def test_accepted_but_wrong_specs_are_refused(case):
    edit, expected = SILENT_CASES[case]
    assert refusal(edit).startswith(expected)
