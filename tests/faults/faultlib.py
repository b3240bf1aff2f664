"""Helpers of the fault suite (imported by its test modules: ``from faultlib import ...``)."""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from helpers import node_errors

FIX_SIGMA_M = 10.0
"""1-sigma per horizontal axis of the fault voyage's fixes, m."""
Z_MAX = 3.5
"""A correct solution: every node's north and east error within this many of its own sigmas."""


def sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def leftovers(d: Path) -> list[str]:
    """Temporary files of the atomic writer left in a directory."""
    return sorted(p.name for p in Path(d).iterdir() if p.name.endswith(".part"))


def with_imu(log, t_ns=None, dtheta_rad=None, dv_mps=None):
    """A copy of a log with other /imu arrays (the ones not given are the log's)."""
    return dataclasses.replace(log, imu_t_ns=log.imu_t_ns if t_ns is None else t_ns,
                               imu_dtheta_rad=log.imu_dtheta_rad if dtheta_rad is None else dtheta_rad,
                               imu_dv_mps=log.imu_dv_mps if dv_mps is None else dv_mps)


def with_fixes(log, **cols):
    """A copy of a log whose fixes have the given columns replaced."""
    fx = {k: np.array(v, copy=True) for k, v in log.fixes.items()}
    fx.update(cols)
    return dataclasses.replace(log, fixes=fx)


def fix_cols(log) -> dict:
    """Copies of the log's fix columns, to change."""
    return {k: np.array(v, copy=True) for k, v in log.fixes.items()}


def normalised_error(sol, truth_log) -> float:
    """Largest |north or east error| / own sigma over the solution's nodes."""
    e, i2, _ = node_errors(sol, truth_log)
    return float(np.max(np.abs(e[:, :2]) / sol.pos_sigma_ned_m[i2][:, :2]))


def snapshot(log) -> dict:
    """Copies of a log's arrays, to show that a function left them alone."""
    out = {"imu": [np.array(a, copy=True) for a in (log.imu_t_ns, log.imu_dtheta_rad, log.imu_dv_mps)],
           "warnings": list(log.warnings)}
    if log.fixes is not None:
        out["fixes"] = {k: np.array(v, copy=True) for k, v in log.fixes.items()}
    return out


def same_as(log, snap: dict) -> bool:
    a = [log.imu_t_ns, log.imu_dtheta_rad, log.imu_dv_mps]
    if not all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, snap["imu"])):
        return False
    if log.warnings != snap["warnings"]:
        return False
    if "fixes" in snap:
        return all(np.array_equal(log.fixes[k], v, equal_nan=v.dtype.kind == "f") for k, v in snap["fixes"].items())
    return True


def nmea_lines(n: int, lat0: float = 45.0) -> list[str]:
    """``n`` seconds of a GNSS receiver (ZDA once, then GGA and HDT each second), with checksums."""
    from ins_fg.io.nmea import nmea_checksum

    def cs(body):
        return f"${body}*{nmea_checksum(body):02X}"

    out = [cs("GPZDA,120000.00,01,06,2026,00,00")]
    for k in range(n):
        hh, mm, ss = 12, k // 60, k % 60
        lat = lat0 + k * 1e-5
        dm = f"{int(lat):02d}{(lat - int(lat)) * 60:07.4f}"
        out.append(cs(f"GPGGA,{hh:02d}{mm:02d}{ss:02d}.00,{dm},N,01000.0000,E,1,08,1.0,10.0,M,0.0,M,,"))
        out.append(cs(f"HEHDT,{(10 + 0.01 * k) % 360:.2f},T"))
    return out


# ------------------------------------------------------------------------------ Hypothesis budget
def _fuzz_profile():
    import os

    from hypothesis import HealthCheck, settings

    ci = os.environ.get("CI", "").lower() == "true"
    settings.register_profile("ins-fg-faults", deadline=None, derandomize=ci, database=None if ci else settings().database,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                     HealthCheck.filter_too_much],
                              print_blob=True)
    return settings.get_profile("ins-fg-faults")


FUZZ = _fuzz_profile()
"""The fault suite's Hypothesis settings: no deadline, derandomised (and no example database) in CI
(``CI=true``), so that CI is repeatable; each test sets its own ``max_examples`` (the whole fuzz
part runs in well under a minute)."""


def small_log(path: Path) -> None:
    """Every kind of record in a few kB: nav, fixes, JSON aids, /imu blocks, metadata."""
    from ins_fg.io.mcap_log import LogWriter

    s0 = 1_780_000_000_000_000_000
    rng = np.random.default_rng(8)
    with LogWriter(path, s0) as w:
        t = np.arange(1, 41, dtype=np.int64) * 100_000_000
        w.write_imu(t, rng.integers(-9000, 9000, (40, 3)), rng.integers(-90000, 90000, (40, 3)), block=10)
        tn = np.array([1, 2, 3], np.int64) * 1_000_000_000
        w.write_nav("/ins/nav", tn, [45.0] * 3, [10.0] * 3, [0.0] * 3, [[1.0, 0.0, 0.0]] * 3, [[0.0, 0.0, 90.0]] * 3)
        w.write_fixes("/fix", tn, [45.0] * 3, [10.0] * 3, [0.0] * 3, np.repeat(np.eye(3)[None] * 25.0, 3, 0), "gnss")
        w.write_json("/log", "ins_fg.LogSpeed", tn, [{"t_s": k + 1.0, "kind": "em", "vel_fwd_mps": 5.0,
                                                     "vel_stbd_mps": None, "sigma_mps": 0.1}
                                                    for k in range(3)])
        w.add_metadata("ins_fg.run", {"start_ns": str(s0), "seed": "1"})
