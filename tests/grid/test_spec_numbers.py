"""Every number of a feeder spec is finite and in range, or one SpecError naming the file and the key:
NaN passed ``value < 0`` and inf passed ``value > 0``, and gave wrong "optimal" answers (issue 35)."""

import copy
import math

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_restore.grid import SpecError
from marl_restore.grid.spec import MAX_DER_TOLERANCE, MAX_KW, MAX_VOLTAGE_PU, MAX_WEIGHT, parse_spec, spec_path

BASE = yaml.safe_load(spec_path("ieee13").read_text())
SOURCE = "variant.yaml"


def _breaker(d):
    return d["microgrids"][1]["breakers"][2]  # cb671: a load given as a mapping with its own kW


# every numeric field of the schema: (key as the message names it, setter)
FIELDS = {
    "ders[0].kw": lambda d, v: d["ders"][0].update(kw=v),
    "ders[0].kva": lambda d, v: d["ders"][0].update(kva=v),
    "ders[2].kw": lambda d, v: d["ders"][2].update(kw=v, kva=v),
    "ders[0].phases": lambda d, v: d["ders"][0].update(phases=v),
    "breakers[2].weight": lambda d, v: _breaker(d).update(weight=v),
    "loads[0].kw": lambda d, v: _breaker(d)["loads"][0].update(kw=v),
    "loads[0].weight": lambda d, v: _breaker(d)["loads"][0].update(weight=v),
    "limits.voltage_pu[0]": lambda d, v: d["limits"].update(voltage_pu=[v, 1.05]),
    "limits.voltage_pu[1]": lambda d, v: d["limits"].update(voltage_pu=[0.95, v]),
    "limits.der_tolerance": lambda d, v: d["limits"].update(der_tolerance=v),
}
NASTY = [math.nan, math.inf, -math.inf, 0, 0.0, 1e308, -1e308, -0.0, 5e-324]


def numbers_in_range(spec) -> None:
    """What a parsed spec may hold: finite numbers inside the schema's bounds."""
    for der in spec.ders:
        assert 0 < der.kw <= der.kva <= MAX_KW and der.phases in (1, 2, 3)
    for b in spec.breakers:
        assert math.isfinite(b.weight) and 0 <= b.weight <= MAX_WEIGHT
        for ld in b.loads:
            assert 0 <= ld.weight <= MAX_WEIGHT and (ld.kw is None or 0 < ld.kw <= MAX_KW)
    vmin, vmax = spec.limits.voltage_pu
    assert 0 <= vmin < vmax <= MAX_VOLTAGE_PU
    assert 0 <= spec.limits.der_tolerance <= MAX_DER_TOLERANCE


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(sorted(FIELDS)),
       value=st.one_of(st.sampled_from(NASTY), st.floats(allow_nan=True, allow_infinity=True), st.integers()))
def test_every_numeric_field_is_refused_or_in_range(field, value):
    data = copy.deepcopy(BASE)
    FIELDS[field](data, value)
    try:
        spec = parse_spec(data, source=SOURCE)
    except SpecError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(SOURCE)
        return
    numbers_in_range(spec)


@pytest.mark.parametrize("field", sorted(FIELDS))
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e308])
def test_non_finite_and_huge_are_refused_naming_the_key(field, value):
    data = copy.deepcopy(BASE)
    FIELDS[field](data, value)
    with pytest.raises(SpecError) as info:
        parse_spec(data, source=SOURCE)
    assert field in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_nan_tolerance_on_the_command_line_is_one_error_line(tmp_path, marl_cli):
    data = copy.deepcopy(BASE)
    data["limits"]["der_tolerance"] = math.nan
    path = tmp_path / "nan.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = marl_cli(tmp_path, "task=optimum", f"feeder.spec={path}")
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert str(path) in lines[0] and "limits.der_tolerance" in lines[0] and "finite" in lines[0]
    assert not (tmp_path / "run" / "results.json").exists()
