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
