"""A scenario file with every wrong type: each key of every section, given each TOML type it does
not take, is refused with a ScenarioError that names the key (keys taken from the dataclasses)."""
from __future__ import annotations

import dataclasses
import datetime as dt

import pytest
import tomli_w

from ins_fg.cli import main
from ins_fg.errors import ScenarioError
from ins_fg.scenario import _VEC_LEN, SECTIONS, loads

BASE = {"voyage": {"duration_h": 0.1}}

# one value of each TOML type
VALUES = {"string": "x", "integer": 3, "float": 2.5, "boolean": True, "datetime": dt.datetime(2026, 6, 1, 12, 0),
          "array of strings": ["a", "b"], "array of numbers": [1.0, 2.0], "array of pairs": [[1.0, 2.0]],
          "table": {"a": 1}}


def _accepted(section: str, key: str, default) -> set[str]:
    """The TOML types a key takes, from its dataclass default."""
    if key == "speed_kn":
        return {"integer", "float", "array of numbers"}
    if key == "vertical_sigma_m" or (isinstance(default, (int, float)) and not isinstance(default, bool)):
        return {"integer", "float"}
    if isinstance(default, bool):
        return {"boolean"}
    if isinstance(default, str):
        return {"string"}
    if isinstance(default, list):
        if key in ("route", "outages_h"):
            return {"array of pairs"}
        return {"array of numbers"} | ({"integer", "float"} if key in _VEC_LEN else set())
    raise AssertionError(f"{section}.{key}: no rule for a default of type {type(default).__name__}")


KEYS = [(sec, f.name, getattr(cls(), f.name)) for sec, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


def test_every_section_and_key_is_covered():
    assert {s for s, _, _ in KEYS} == set(SECTIONS) and len(KEYS) > 100


@pytest.mark.parametrize("section,key,default", KEYS, ids=[f"{s}.{k}" for s, k, _ in KEYS])
def test_a_wrong_type_names_the_key(section, key, default):
    ok = _accepted(section, key, default)
    for kind, value in VALUES.items():
        if kind in ok:
            continue
        data = {**BASE, section: {**BASE.get(section, {}), key: value}}
        with pytest.raises(ScenarioError) as e:
            loads(tomli_w.dumps(data))
        assert f"'{section}.{key}" in str(e.value), (kind, str(e.value))


@pytest.mark.parametrize("section", list(SECTIONS) + ["scenario"])
def test_a_section_that_is_not_a_table_names_the_section(section):
    with pytest.raises(ScenarioError, match=rf"'{section}': expected a table \[{section}\]"):
        loads(tomli_w.dumps({**({} if section == "voyage" else BASE), section: 5} if section != "voyage"
                            else {"voyage": 5}))


@pytest.mark.parametrize("key,value,msg", [("seed", "abc", "whole number"), ("seed", 1.5, "whole number"),
                                           ("seed", -1, "whole number >= 0"), ("seed", True, "whole number"),
                                           ("name", 7, "expected a string"), ("colour", "red", "unknown key")])
def test_the_scenario_table_is_checked(key, value, msg):
    with pytest.raises(ScenarioError, match=rf"'scenario\.{key}'.*{msg}"):
        loads(tomli_w.dumps({**BASE, "scenario": {key: value}}))


def test_speeds_per_leg_are_taken():
    sc = loads(tomli_w.dumps({"voyage": {"duration_h": 0.1, "route": [[45.0, 0.0], [45.1, 0.0], [45.1, 0.2]],
                                         "speed_kn": [10, 14]}}))
    assert sc.voyage.speed_kn == [10.0, 14.0]
    with pytest.raises(ScenarioError, match=r"'voyage.speed_kn\[1\]': expected a number"):
        loads(tomli_w.dumps({"voyage": {"duration_h": 0.1, "speed_kn": [10, "fast"]}}))


def test_the_cli_says_it_in_one_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(tomli_w.dumps({**BASE, "fixes": {"sigma_m": "ten"}}))
    before = p.read_bytes()
    assert main(["simulate", str(p), "-o", str(tmp_path / "v.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'fixes.sigma_m': expected a number, got str 'ten'" in err
    assert p.read_bytes() == before and not (tmp_path / "v.mcap").exists()


def test_a_vanishing_output_rate_is_a_scenario_error():
    """Found by the fuzzer: ins.nav_rate_hz = 5e-324 overflowed the divisor check (OverflowError)."""
    import pytest as _pytest

    from ins_fg.errors import ScenarioError
    from ins_fg.scenario import from_dict

    with _pytest.raises(ScenarioError, match="ins.nav_rate_hz"):
        from_dict({"ins": {"nav_rate_hz": 5e-324}, "voyage": {"duration_h": 1.0}})
