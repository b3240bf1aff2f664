"""Which smoothing path a log takes (ins_fg.smoothing.dispatch), and the clear errors when the log
and the settings disagree."""
import dataclasses

import pytest
from helpers import scenario

from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoothing.dispatch import ProblemChoiceError, pick_problem


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("choice")
    out = {}
    for typ in ("semi_analytic", "strapdown"):
        sc = scenario(voyage={"duration_h": 0.1, "route": [[45.0, 10.0]]},
                      ins={"type": typ, "rate_hz": 10.0, "nav_rate_hz": 1.0})
        p = d / f"{typ}.mcap"
        simulate(sc, p)
        out[typ] = read_log(p)
    return out


def test_auto_picks_by_what_the_log_holds(logs):
    assert pick_problem(logs["strapdown"]) == ("raw_imu", "strapdown")
    assert pick_problem(logs["semi_analytic"]) == ("ins_output", "semi_analytic")
    assert pick_problem(logs["strapdown"], "ins_output") == ("ins_output", "strapdown")
    no_imu = dataclasses.replace(logs["strapdown"], imu_t_ns=None, imu_dtheta_rad=None, imu_dv_mps=None)
    assert pick_problem(no_imu) == ("ins_output", "strapdown")


def test_platform_log_on_the_raw_imu_path_names_the_path_it_needs(logs):
    with pytest.raises(ProblemChoiceError, match="semi_analytic INS's.*needs the INS-output path"):
        pick_problem(logs["semi_analytic"], "raw_imu")


def test_raw_imu_log_given_a_platform_type_names_the_path_it_needs(logs):
    with pytest.raises(ProblemChoiceError, match="scenario says its INS is strapdown.*raw strapdown /imu.*raw-IMU path"):
        pick_problem(logs["strapdown"], ins_type="semi_analytic")


def test_foreign_output_log_needs_its_type(logs):
    lg = dataclasses.replace(logs["semi_analytic"], metadata={}, imu_t_ns=None)
    with pytest.raises(ProblemChoiceError, match="give --ins TYPE"):
        pick_problem(lg)
    assert pick_problem(lg, ins_type="geometric") == ("ins_output", "geometric")
    empty = dataclasses.replace(lg, nav={})
    with pytest.raises(ProblemChoiceError, match="nothing to smooth"):
        pick_problem(empty)
    with pytest.raises(ProblemChoiceError, match="expected one of"):
        pick_problem(lg, ins_type="gimbal")
