"""Foxglove-valid output: every JSON message satisfies the JSON schema its channel declares, and
every LocationFix satisfies Foxglove's published schema (datasets/foxglove/LocationFix.json).

The checks are generic: they validate whatever JSON topics a file holds, so topics added later
are covered as soon as they appear in a simulated log or a solution.
"""
from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from helpers import scenario

from ins_fg.io.schemas import SCHEMAS
from ins_fg.simulate import simulate

FOXGLOVE_LOCATION_FIX = Path(__file__).resolve().parent.parent / "datasets" / "foxglove" / "LocationFix.json"


def _json_messages(path):
    """(topic, schema name, schema encoding, schema text, message dict) of every JSON message."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for sch, ch, msg in make_reader(f).iter_messages():
            if ch.message_encoding == "json":
                out.append((ch.topic, sch.name, sch.encoding, sch.data, json.loads(msg.data)))
    return out


def _check_file(path):
    """Validate every JSON message of ``path``; returns {topic: message count} and the fixes."""
    msgs = _json_messages(path)
    assert msgs, f"{path}: no JSON messages"
    validators, counts, fixes = {}, {}, []
    for topic, name, enc, text, rec in msgs:
        assert enc == "jsonschema", f"{topic}: schema encoding {enc!r}"
        if name not in validators:
            sch = json.loads(text)
            jsonschema.Draft202012Validator.check_schema(sch)
            props = sch["properties"]
            assert props and all("type" in p for p in props.values()), f"{topic}: schema {name} has untyped fields"
            assert sch == SCHEMAS[name], f"{topic}: declared schema {name} differs from the registry"
            validators[name] = jsonschema.Draft202012Validator(sch)
        v = validators[name]
        errs = sorted(v.iter_errors(rec), key=str)
        assert not errs, f"{path} {topic} ({name}): {errs[0].message} in {rec}"
        undeclared = set(rec) - set(v.schema["properties"])
        assert not undeclared, f"{topic}: fields {sorted(undeclared)} not declared in ins_fg.io.schemas ({name})"
        counts[topic] = counts.get(topic, 0) + 1
        if name == "foxglove.LocationFix":
            fixes.append(rec)
    return counts, fixes


@pytest.fixture(scope="module")
def files(tmp_path_factory, voyage_and_solution):
    d = tmp_path_factory.mktemp("schemas")
    voyage, sol = voyage_and_solution
    platform = d / "platform.mcap"
    simulate(scenario(voyage={"duration_h": 0.1, "route": [[45.0, 10.0]]}, ins={"type": "semi_analytic", "rate_hz": 5.0},
                      height={"source": "depth_gauge"}, fixes={"interval_h": 0.05}), platform)
    return voyage, sol, platform


def test_every_json_message_satisfies_its_declared_schema(files):
    voyage, sol, platform = files
    cv, _ = _check_file(voyage)
    assert {"/truth/nav", "/ins/nav", "/fix", "/truth/fix", "/log", "/heading"} <= set(cv)
    cs, _ = _check_file(sol)
    assert {"/solution/nav", "/solution/imu_errors", "/solution/fix"} <= set(cs)
    cp, _ = _check_file(platform)
    assert {"/ins/state", "/depth"} <= set(cp)


def test_an_ins_output_solution_satisfies_its_schemas(files, tmp_path):
    """An INS-output solution (the platform log smoothed) adds /solution/ins_errors: every message
    satisfies ins_fg.InsErrors."""
    import ins_fg

    _, _, platform = files
    out = tmp_path / "sol_platform.mcap"
    ins_fg.smooth(str(platform)).to_mcap(str(out))
    cs, _ = _check_file(out)
    assert {"/solution/nav", "/solution/ins_errors", "/solution/imu_errors", "/solution/fix"} <= set(cs)


def test_location_fixes_satisfy_foxglove_published_schema(files):
    fox = json.loads(FOXGLOVE_LOCATION_FIX.read_text())
    assert fox["title"] == "foxglove.LocationFix"
    jsonschema.Draft202012Validator.check_schema(fox)
    v = jsonschema.Draft202012Validator(fox)
    n = 0
    for path in files:
        _, fixes = _check_file(path)
        for rec in fixes:
            errs = list(v.iter_errors(rec))
            assert not errs, f"{path}: {errs[0].message} in {rec}"
            assert set(rec) == set(fox["properties"])
            n += 1
    assert n > 30


def test_schemas_reject_bad_messages():
    nav = jsonschema.Draft202012Validator(SCHEMAS["ins_fg.NavSolution"])
    good = {"t_s": 1.0, "lat_deg": 45.0, "lon_deg": 10.0, "height_m": 0.0, "vel_ned_mps": [1, 2, 3], "rpy_deg": [0, 0, 90]}
    assert nav.is_valid(good)
    assert not nav.is_valid({**good, "vel_ned_mps": [1, 2]})
    assert not nav.is_valid({k: x for k, x in good.items() if k != "t_s"})
    assert not nav.is_valid({**good, "lat_deg": "45N"})
    assert not nav.is_valid({**good, "lat_deg": 91.0})
    fox = jsonschema.Draft202012Validator(json.loads(FOXGLOVE_LOCATION_FIX.read_text()))
    fix = {"timestamp": {"sec": 1, "nsec": 5}, "frame_id": "gnss", "latitude": 45.0, "longitude": 10.0, "altitude": 0.0,
           "position_covariance": [1.0] * 9, "position_covariance_type": 2}
    assert fox.is_valid(fix)
    assert not fox.is_valid({**fix, "position_covariance_type": 7})
    assert not fox.is_valid({**fix, "timestamp": {"sec": 1, "nsec": 10**9}})


def test_writer_refuses_an_unregistered_schema(tmp_path):
    from ins_fg.errors import LogError
    from ins_fg.io.mcap_log import LogWriter

    out = tmp_path / "x.mcap"
    with pytest.raises(LogError, match="ins_fg.io.schemas"):
        with LogWriter(out, 0) as w:
            w.write_json("/thing", "ins_fg.Thing", [0], [{"t_s": 0.0}])
    assert not out.exists()
