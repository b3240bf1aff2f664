"""Long navigation topics are decoded in batches straight into columns (bounded memory): the same
arrays as one parse, and errors still name the message by its number in the topic."""
import numpy as np
import pytest
from helpers import scenario

import ins_fg.io.mcap_log as ml
from ins_fg.errors import LogError
from ins_fg.simulate import simulate


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("batches") / "v.mcap"
    simulate(scenario(voyage={"duration_h": 0.2, "route": [[45.0, 10.0]]},
                      ins={"type": "semi_analytic", "rate_hz": 10.0, "nav_rate_hz": 1.0}), p)
    return p


def test_batched_equals_one_parse(log_path, monkeypatch):
    whole = ml.read_log(log_path, with_imu=False)
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    part = ml.read_log(log_path, with_imu=False)
    for topic in ("/ins/nav", "/truth/nav"):
        a, b = whole.nav[topic], part.nav[topic]
        assert len(a) == len(b) > 97 * 3
        for f in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert set(a.extra) == set(b.extra)
        np.testing.assert_array_equal(whole.log_time_ns[topic], part.log_time_ns[topic])


def test_an_error_in_a_later_batch_names_the_message(log_path, monkeypatch, tmp_path):
    """A /ins/nav record whose t_s disagrees with its log time, in the third batch: the error names
    its number in the topic, not in the batch."""
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    real = ml._decode_json

    def tamper(path, topic, parts, lts, offset=0):
        recs = real(path, topic, parts, lts, offset)
        if topic == "/ins/nav" and offset == 2 * 97:
            recs[5]["t_s"] += 10.0
        return recs

    monkeypatch.setattr(ml, "_decode_json", tamper)
    with pytest.raises(LogError, match=r"message 200 on /ins/nav"):
        ml.read_log(log_path, with_imu=False)


def test_batches_are_decoded_while_reading(log_path, monkeypatch):
    """No more than one batch of raw navigation messages is held at a time (the reader decodes
    them as they arrive), and the arrays are those of one parse."""
    whole = ml.read_log(log_path, with_imu=False)
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    held = []
    real = ml._Collector._decode_nav

    def watch(self, topic):
        real(self, topic)
        if topic in ("/ins/nav", "/truth/nav"):
            held.append(len(self.json[topic][0]))

    monkeypatch.setattr(ml._Collector, "_decode_nav", watch)
    part = ml.read_log(log_path, with_imu=False)
    assert held and max(held) <= 97
    np.testing.assert_array_equal(whole.nav["/ins/nav"].lat_deg, part.nav["/ins/nav"].lat_deg)


def test_streamed_file_batches(log_path, monkeypatch, tmp_path):
    """A cut file (read front to back, message by message) gives the same arrays in batches."""
    cut = tmp_path / "cut.mcap"
    data = log_path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.8)])
    whole = ml.read_log(cut, with_imu=False)
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    part = ml.read_log(cut, with_imu=False)
    a, b = whole.nav["/ins/nav"], part.nav["/ins/nav"]
    assert len(a) == len(b) > 97 * 2
    for f in ("t_s", "lat_deg", "vel_ned_mps"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_missing_and_nan_t_s_in_a_batch_read_early(log_path, monkeypatch):
    """In a batch decoded while reading, a record without t_s gets its log time (checked against
    the start at the end), and a NaN t_s is refused by its number in the topic."""
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    real = ml._decode_json

    def drop(path, topic, parts, lts, offset=0):
        recs = real(path, topic, parts, lts, offset)
        if topic == "/ins/nav" and offset == 97:
            del recs[3]["t_s"]
        return recs

    monkeypatch.setattr(ml, "_decode_json", drop)
    log = ml.read_log(log_path, with_imu=False)
    nav = log.nav["/ins/nav"]
    assert nav.t_s[100] == (log.log_time_ns["/ins/nav"][100] - log.start_ns) / 1e9
    assert abs(nav.t_s[100] - nav.t_s[99] - 1.0) < 1e-6

    def nan(path, topic, parts, lts, offset=0):
        recs = real(path, topic, parts, lts, offset)
        if topic == "/ins/nav" and offset == 97:
            recs[7]["t_s"] = float("nan")
        return recs

    monkeypatch.setattr(ml, "_decode_json", nan)
    with pytest.raises(LogError, match=r"message 105 on /ins/nav .* t_s = nan is not a finite number"):
        ml.read_log(log_path, with_imu=False)
