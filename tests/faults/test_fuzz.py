"""Hypothesis fuzzing of the three parsers of outside input, with a bounded budget (faultlib.FUZZ):

* the scenario parser: random TOML tables and values give a ScenarioError or a valid scenario
  (which round-trips through its own TOML), nothing else;
* the MCAP reader: random byte mutations of a small valid log give a LogError or a log (and
  check_log on it a LogError or a report), nothing else; the file is never modified;
* the NMEA importer: random byte mutations of a small valid file give counted bad lines (or "nothing
  usable"), never a crash; the output reads back without warnings.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import event, given, settings
from hypothesis import strategies as st

from ins_fg.errors import LogError, NmeaError, ScenarioError
from ins_fg.io.mcap_log import read_log
from ins_fg.io.nmea import SKIP_REASONS
from ins_fg.io.nmea_import import import_nmea
from ins_fg.log_checks import check_log
from ins_fg.scenario import SECTIONS, from_dict, loads

from faultlib import FUZZ, nmea_lines, sha256, small_log

# ------------------------------------------------------------------------------------------ scenario
SCALARS = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                    st.text(max_size=12), st.datetimes(min_value=dt.datetime(1900, 1, 1), max_value=dt.datetime(2200, 1, 1)))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=8)


@st.composite
def near_valid_value(draw, default, wild: bool):
    """A value for a key: its default, the default scaled, any number in its place, or (if
    ``wild``) anything at all."""
    kind = draw(st.integers(0, 3 if wild else 2))
    num = isinstance(default, (int, float)) and not isinstance(default, bool)
    nums = isinstance(default, list) and default and all(isinstance(x, (int, float)) for x in default)
    if kind == 1 and num:
        return default * draw(st.floats(0.0, 3.0))
    if kind == 1 and nums:
        return [x * draw(st.floats(0.0, 3.0)) for x in default]
    if kind == 2 and num:
        return draw(st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0, -1, 1e9, 1e-9])))
    if kind == 2 and nums:
        return [draw(st.floats(-1e3, 1e3)) for _ in default]
    if kind == 2 and isinstance(default, str):
        return draw(st.text(max_size=10))
    if kind == 3:
        return draw(VALUES)
    return default


@st.composite
def scenario_dicts(draw):
    d = {}
    wild = draw(st.sampled_from([0, 0, 1, 4]))  # in ten
    for sec in draw(st.lists(st.sampled_from(list(SECTIONS)), max_size=5, unique=True)):
        fields = {f.name: getattr(SECTIONS[sec](), f.name) for f in dataclasses.fields(SECTIONS[sec])}
        keys = draw(st.lists(st.sampled_from(sorted(fields)), max_size=5, unique=True))
        d[sec] = {k: draw(near_valid_value(fields[k], draw(st.integers(0, 9)) < wild)) for k in keys}
        if draw(st.integers(0, 19)) == 0:
            d[sec][draw(st.text(max_size=8))] = draw(VALUES)
    v = d.setdefault("voyage", {})
    if draw(st.integers(0, 9)):
        v["duration_h"] = draw(st.floats(0.01, 100.0))
    elif draw(st.booleans()):
        v["duration_h"] = draw(VALUES)
    if "route" in v and isinstance(v["route"], list):
        v["route"] = v["route"][:4]
    if draw(st.integers(0, 9)) == 0:
        d["scenario"] = draw(st.one_of(VALUES, st.fixed_dictionaries({"seed": st.one_of(st.integers(0, 2**64), VALUES),
                                                                     "name": st.one_of(st.text(max_size=8), VALUES)})))
    if draw(st.integers(0, 19)) == 0:
        d[draw(st.text(max_size=8))] = draw(VALUES)
    return d


def _parse(d: dict):
    try:
        sc = from_dict(d)
    except ScenarioError as e:
        assert str(e)
        event(f"ScenarioError {str(e).split(':')[0]}")
        return None
    event("valid scenario")
    return sc


@settings(FUZZ, max_examples=600)
@given(scenario_dicts())
def test_fuzz_the_scenario_parser_gives_a_scenario_error_or_a_valid_scenario(d):
    sc = _parse(d)
    if sc is not None:
        again = loads(sc.to_toml(), name=sc.name)
        assert again.to_dict() == sc.to_dict()


@settings(FUZZ, max_examples=250)
@given(scenario_dicts())
def test_fuzz_scenario_toml_text_gives_a_scenario_error_or_a_valid_scenario(d):
    try:
        text = tomli_w.dumps(d)
    except (TypeError, ValueError):  # not representable as TOML (e.g. a NaN key or a None)
        return
    try:
        loads(text)
    except ScenarioError:
        pass


@settings(FUZZ, max_examples=400)
@given(st.text(max_size=200))
def test_fuzz_any_text_gives_a_scenario_error_or_a_valid_scenario(text):
    try:
        loads("[voyage]\nduration_h = 1\n" + text)
    except ScenarioError:
        pass


# ------------------------------------------------------------------------------------------ MCAP
SMALL: Path = Path()


@pytest.fixture(scope="module")
def small_mcap(tmp_path_factory) -> bytes:
    global SMALL
    SMALL = tmp_path_factory.mktemp("fuzz") / "small.mcap"
    small_log(SMALL)
    assert read_log(SMALL).warnings == []
    return SMALL.read_bytes()


MUTATION = st.tuples(st.sampled_from(["flip", "set", "delete", "insert", "cut", "dup"]), st.integers(0, 10**6),
                     st.integers(1, 64), st.binary(min_size=1, max_size=16))


def _mutate(data: bytes, muts) -> bytes:
    b = bytearray(data)
    for op, at, n, junk in muts:
        if not b:
            break
        i = at % len(b)
        if op == "flip":
            b[i] ^= 1 << (n % 8)
        elif op == "set":
            b[i:i + len(junk)] = junk
        elif op == "delete":
            del b[i:i + n]
        elif op == "insert":
            b[i:i] = junk
        elif op == "cut":
            del b[i:]
        else:
            b[i:i] = b[i:i + n]
    return bytes(b)


@settings(FUZZ, max_examples=1500)
@given(st.lists(MUTATION, min_size=1, max_size=4))
def test_fuzz_the_mcap_reader_gives_a_log_error_or_a_log(small_mcap, muts):
    data = _mutate(small_mcap, muts)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.mcap"
        p.write_bytes(data)
        before = sha256(p)
        try:
            log = read_log(p)
        except LogError as e:
            assert str(p) in str(e) or "IMU block" in str(e)
            event("LogError")
            return
        finally:
            assert sha256(p) == before
        event("a log, with warnings" if log.warnings else "a log, no warning")
        if not log.warnings:  # nothing changed in silence: what was read is what was written
            ref = read_log(SMALL)
            for k in ("imu_t_ns", "imu_dtheta_rad", "imu_dv_mps"):
                assert np.array_equal(getattr(log, k), getattr(ref, k)), k
            assert log.fixes is None or all(np.array_equal(log.fixes[k], ref.fixes[k]) for k in ref.fixes)
            assert all(np.array_equal(log.nav[t].lat_deg, ref.nav[t].lat_deg) for t in log.nav)
            assert log.json_topics == {t: v for t, v in ref.json_topics.items() if t in log.json_topics}
        if log.imu_t_ns is not None:
            assert len(log.imu_t_ns) == len(log.imu_dtheta_rad) == len(log.imu_dv_mps)
        try:
            check_log(log)
        except LogError:
            pass


# ------------------------------------------------------------------------------------------ NMEA
VALID_NMEA = "\n".join(nmea_lines(20)).encode()
LINE_MUTATION = st.tuples(st.sampled_from(["flip", "set", "delete", "insert", "cut", "dup"]),
                          st.integers(0, 10**6), st.integers(1, 80),
                          st.one_of(st.binary(min_size=1, max_size=12), st.sampled_from([b"\r", b"\n", b"\x00", b"\r\n",
                                                                                          b"$", b"*", b",", b"\xef\xbb\xbf"])))


@settings(FUZZ, max_examples=400)
@given(st.lists(LINE_MUTATION, min_size=1, max_size=6))
def test_fuzz_the_nmea_importer_counts_bad_lines_and_never_crashes(muts):
    data = _mutate(VALID_NMEA, muts)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "ship_gps.txt"
        src.write_bytes(data)
        before = sha256(src)
        out = Path(d) / "o.mcap"
        try:
            s = import_nmea([src], out)
        except NmeaError as e:
            assert "nothing usable" in str(e) and not out.exists()
            event("nothing usable")
            return
        finally:
            assert sha256(src) == before
        event("imported, bad lines" if s["skipped_total"] else "imported, every line")
        assert s["used"] + s["skipped_total"] == s["lines"]
        assert set(s["skipped"]) <= set(SKIP_REASONS) and "parser_error" not in s["skipped"]
        log = read_log(out)
        assert log.warnings == []
        if log.fixes is not None:
            assert np.isfinite(log.fixes["lat_deg"]).all() and (np.abs(log.fixes["lat_deg"]) <= 90).all()
            assert all(math.isfinite(x) for x in log.fixes["t_s"])
