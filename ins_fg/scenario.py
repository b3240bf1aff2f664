"""Scenario files: TOML in, validated dataclasses out.

Every key is optional except ``voyage.duration_h``. Unknown keys, wrong types, NaN and values
outside physical sense raise :class:`~ins_fg.errors.ScenarioError` naming the key. A scenario is
a TOML path or the name of a built-in file in ``datasets/scenarios/``. The full key reference
with units is in ``docs/scenario.md``.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import re
import tomllib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import tomli_w

from .errors import ScenarioError
from .modulation import MODES, Modulation
from .sensors.model import ESG_COEF_KEYS, ESG_SIGMA_KEYS, RATE_GYRO_KEYS, AccelConfig, GyroConfig
from .sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "datasets" / "scenarios"
INS_TYPES = ("strapdown", "semi_analytic", "geometric", "analytic", "esg")
IMPLEMENTED_INS = ("strapdown", "semi_analytic", "geometric", "analytic", "esg")
PLATFORM_INS = ("semi_analytic", "geometric", "analytic")
LEVEL_PLATFORM_INS = ("semi_analytic", "geometric")
"""Types whose accelerometers sit on a level platform mechanised in ``ins.azimuth``."""
NORTH_POINTING_MAX_LAT_DEG = 89.0
"""A north-pointing platform is refused on a route that goes farther from the equator than this:
its azimuth torquing rate ``V_E tan(lat) / R`` grows without bound toward the pole."""


@dataclass
class VoyageCfg:
    """``[voyage]``: start (ISO 8601 UTC), duration_h (h), route ([lat_deg, lon_deg] list),
    speed_kn (kn, one or one per leg), heading_deg (stationary ship), track
    (great_circle | rhumb), turn_rate_dps (deg/s), accel_mps2 (m/s^2), start_at_rest,
    depth_m (m below sea level)."""

    duration_h: float = float("nan")
    start: str = "2026-06-01T00:00:00Z"
    route: list = field(default_factory=lambda: [[45.0, -30.0]])
    speed_kn: Any = 12.0
    heading_deg: float = 0.0
    track: str = "great_circle"
    turn_rate_dps: float = 0.5
    accel_mps2: float = 0.05
    start_at_rest: bool = False
    depth_m: float = 0.0


@dataclass
class SeaCfg:
    """``[sea]``: amplitudes (deg, m) and periods (s) of roll, pitch, yaw and heave."""

    roll_amp_deg: float = 0.0
    roll_period_s: float = 10.0
    pitch_amp_deg: float = 0.0
    pitch_period_s: float = 7.0
    yaw_amp_deg: float = 0.0
    yaw_period_s: float = 12.0
    heave_amp_m: float = 0.0
    heave_period_s: float = 9.0


@dataclass
class InsCfg:
    """``[ins]``: type, azimuth (north | free | wander), rate_hz (IMU/platform loop, Hz),
    rotation (none | single_axis | single_axis_indexed | dual_axis), rotation_period_s (s),
    rotation_move_s (s), rotation_alternate, nav_rate_hz (output rate, Hz), height_tau_s
    (height-aiding loop time constant, s), pickoff_bias_arcsec ([roll, pitch, azimuth] gimbal
    pick-off biases of the platform types, arcsec), pickoff_noise_arcsec (1-sigma white noise of
    each pick-off reading, arcsec); the rotation table's angle encoders (strapdown with rotation):
    encoder_rate_hz (reading rate, Hz), encoder_bias_arcsec ([alpha, beta] zero offsets, arcsec),
    encoder_scale_ppm ([alpha, beta] scale-factor errors, ppm), encoder_noise_arcsec (1-sigma
    white noise of a reading, arcsec), encoder_quantum_arcsec (least count, arcsec; 0 = none); the
    ESG INS (docs/esg.md): esg_spin_dec_deg and esg_spin_ra_deg ([rotor 1, rotor 2] declination and
    right ascension of each spin axis at the voyage start, deg), esg_pickoff_bias_arcsec
    ([az1, el1, az2, el2] optical pick-off zero offsets, arcsec), esg_pickoff_scale_ppm (same order,
    ppm), esg_pickoff_noise_arcsec (1-sigma white noise per angle reading, arcsec), esg_vel_tau_s
    (time constant of the velocity loop that blends accelerometers with the ESG position, s)."""

    type: str = "strapdown"
    azimuth: str = "wander"
    rate_hz: float = 100.0
    rotation: str = "none"
    rotation_period_s: float = 600.0
    rotation_move_s: float = 10.0
    rotation_alternate: bool = True
    nav_rate_hz: float = 1.0
    height_tau_s: float = 100.0
    pickoff_bias_arcsec: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    pickoff_noise_arcsec: float = 0.0
    encoder_rate_hz: float = 10.0
    encoder_bias_arcsec: list = field(default_factory=lambda: [0.0, 0.0])
    encoder_scale_ppm: list = field(default_factory=lambda: [0.0, 0.0])
    encoder_noise_arcsec: float = 1.0
    encoder_quantum_arcsec: float = 1.0
    esg_spin_dec_deg: list = field(default_factory=lambda: [85.0, 0.0])
    esg_spin_ra_deg: list = field(default_factory=lambda: [0.0, 90.0])
    esg_pickoff_bias_arcsec: list = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    esg_pickoff_scale_ppm: list = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    esg_pickoff_noise_arcsec: float = 0.0
    esg_vel_tau_s: float = 600.0


@dataclass
class InitCfg:
    """``[init]``: initial INS errors: pos_error_ned_m (m), vel_error_ned_mps (m/s),
    att_error_deg (roll, pitch, heading errors, deg)."""

    pos_error_ned_m: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_error_ned_mps: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    att_error_deg: list = field(default_factory=lambda: [0.0, 0.0, 0.0])


VERTICAL_TO_HORIZONTAL = 1.5
"""Default ratio of a fix's vertical to horizontal 1-sigma (GNSS: VDOP is typically 1.5 HDOP)."""


@dataclass
class FixesCfg:
    """``[fixes]``: enabled, interval_h (h), sigma_m (1-sigma horizontal per axis, m), kind
    (gnss | celestial | radio | radar), outages_h ([[start_h, end_h], ...]), outlier_rate
    (probability a fix is a gross outlier), outlier_min_m (smallest gross error, m),
    vertical_sigma_m (1-sigma of the altitude, m; default 1.5 sigma_m)."""

    enabled: bool = True
    interval_h: float = 1.0
    sigma_m: float = 10.0
    kind: str = "gnss"
    outages_h: list = field(default_factory=list)
    outlier_rate: float = 0.0
    outlier_min_m: float = 1000.0
    vertical_sigma_m: float | None = None


@dataclass
class ResetCfg:
    """``[reset]``: at_fixes (reset at each accepted fix), gate_m (a fix farther than this from the
    INS position is not used for a reset, m), kind (position: latitude and longitude only; full:
    position and horizontal velocity), vel_sigma_mps (1-sigma per horizontal axis of the velocity
    reference a full reset uses, m/s), damping (velocity damping from the log), damping_ratio
    (zeta of the damped Schuler loop), damping_k2 (the dimensionless gain K2 of DOMAIN.md 5.3;
    K1 = 2 zeta omega_s sqrt(1 + K2))."""

    at_fixes: bool = False
    gate_m: float = 5000.0
    kind: str = "position"
    vel_sigma_mps: float = 0.05
    damping: bool = False
    damping_ratio: float = 0.5
    damping_k2: float = 0.0


@dataclass
class LogCfg:
    """``[log]``: enabled, kind (em: speed through water, forward axis; doppler: bottom-track
    velocity over ground, forward and starboard), rate_hz (Hz), sigma_mps (m/s),
    scale_factor_ppm (ppm), current_ned_mps ([north, east] water current, m/s)."""

    enabled: bool = False
    kind: str = "em"
    rate_hz: float = 1.0
    sigma_mps: float = 0.05
    scale_factor_ppm: float = 0.0
    current_ned_mps: list = field(default_factory=lambda: [0.0, 0.0])


@dataclass
class HeadingCfg:
    """``[heading]``: enabled, kind (gyrocompass | gnss), rate_hz (Hz), sigma_deg (deg),
    bias_deg (deg)."""

    enabled: bool = False
    kind: str = "gyrocompass"
    rate_hz: float = 1.0
    sigma_deg: float = 0.1
    bias_deg: float = 0.0


@dataclass
class HeightCfg:
    """``[height]``: source (sea_level | depth_gauge), sigma_m (depth-gauge noise, m),
    rate_hz (depth-gauge rate, Hz)."""

    source: str = "sea_level"
    sigma_m: float = 0.1
    rate_hz: float = 1.0


SECTIONS: dict[str, type] = {
    "voyage": VoyageCfg, "sea": SeaCfg, "ins": InsCfg, "init": InitCfg, "gyro": GyroConfig,
    "accel": AccelConfig, "fixes": FixesCfg, "reset": ResetCfg, "log": LogCfg,
    "heading": HeadingCfg, "height": HeightCfg,
}
_VEC_LEN = {"bias_degph": 3, "harmonic_amp_degph": 3, "scale_factor_ppm": 3, "scale_factor_asym_ppm": 3,
            "misalignment_arcsec": 6, "bias_ug": 3, "cross_coupling_ug_per_g2": 3, "pos_error_ned_m": 3,
            "vel_error_ned_mps": 3, "att_error_deg": 3, "current_ned_mps": 2,
            "mass_unbalance_degph_per_g": 6, "anisoelastic_degph_per_g2": 3, "torquer_scale_factor_ppm": 3,
            "pickoff_bias_arcsec": 3, "encoder_bias_arcsec": 2, "encoder_scale_ppm": 2,
            "esg_spin_dec_deg": 2, "esg_spin_ra_deg": 2, "esg_pickoff_bias_arcsec": 4, "esg_pickoff_scale_ppm": 4,
            **{k: 2 for k in ESG_COEF_KEYS}}
_ENUMS = {("voyage", "track"): ("great_circle", "rhumb"), ("ins", "type"): INS_TYPES,
          ("ins", "azimuth"): ("north", "free", "wander"), ("ins", "rotation"): MODES,
          ("gyro", "model"): ("rlg", "floated", "esg"), ("reset", "kind"): ("position", "full"), ("accel", "model"): ("pendulous", "axial", "string"),
          ("fixes", "kind"): ("gnss", "celestial", "radio", "radar"), ("log", "kind"): ("em", "doppler"),
          ("heading", "kind"): ("gyrocompass", "gnss"), ("height", "source"): ("sea_level", "depth_gauge"),
          ("gyro", "preset"): tuple(GYRO_PRESETS), ("accel", "preset"): tuple(ACCEL_PRESETS)}


@dataclass
class Scenario:
    """A validated scenario: one dataclass per TOML section, plus its name and seed."""

    voyage: VoyageCfg
    sea: SeaCfg = field(default_factory=SeaCfg)
    ins: InsCfg = field(default_factory=InsCfg)
    init: InitCfg = field(default_factory=InitCfg)
    gyro: GyroConfig = field(default_factory=GyroConfig)
    accel: AccelConfig = field(default_factory=AccelConfig)
    fixes: FixesCfg = field(default_factory=FixesCfg)
    reset: ResetCfg = field(default_factory=ResetCfg)
    log: LogCfg = field(default_factory=LogCfg)
    heading: HeadingCfg = field(default_factory=HeadingCfg)
    height: HeightCfg = field(default_factory=HeightCfg)
    name: str = "scenario"
    seed: int = 0

    @property
    def duration_s(self) -> float:
        """Voyage length, s."""
        return self.voyage.duration_h * 3600.0

    @property
    def dt_ns(self) -> int:
        """IMU sample interval, integer ns."""
        return int(round(1e9 / self.ins.rate_hz))

    @property
    def start_ns(self) -> int:
        """Voyage start, Unix time in integer ns."""
        s = self.voyage.start.replace("Z", "+00:00")
        dt = datetime.fromisoformat(s)
        if dt.tzinfo is None:
            dt = dt.replace(tzinfo=timezone.utc)
        return int(round(dt.timestamp())) * 1_000_000_000

    def to_dict(self) -> dict:
        """Plain dict of every section (TOML-serialisable)."""
        out = {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}
        out["scenario"] = {"name": self.name, "seed": self.seed}
        return out

    def to_toml(self) -> str:
        """The resolved scenario as TOML: every key, presets expanded; loads back identically."""
        return tomli_w.dumps(self.to_dict())


# ----------------------------------------------------------------------------- parsing
def _err(key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"scenario key '{key}': {msg}")


def _check_number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(key, f"expected a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(v):
        raise _err(key, f"expected a finite number, got {v!r}")
    return float(v)


def _coerce(section: str, key: str, v: Any, default: Any) -> Any:
    full = f"{section}.{key}"
    if key == "speed_kn":  # one speed, or one per leg (its default is a number)
        if isinstance(v, list):
            return [_check_number(f"{full}[{i}]", x) for i, x in enumerate(v)]
        return _check_number(full, v)
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise _err(full, f"expected true or false, got {v!r}")
        return v
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        return _check_number(full, v)
    if isinstance(default, str):
        if not isinstance(v, str):
            raise _err(full, f"expected a string, got {type(v).__name__} {v!r}")
        allowed = _ENUMS.get((section, key))
        if allowed and v not in allowed:
            raise _err(full, f"expected one of {', '.join(allowed)}; got {v!r}")
        return v
    if key == "vertical_sigma_m":
        return _check_number(full, v)
    if isinstance(default, list):
        if not isinstance(v, list):
            if key in _VEC_LEN and not isinstance(v, bool) and isinstance(v, (int, float)):
                return [_check_number(full, v)] * _VEC_LEN[key]
            raise _err(full, f"expected a list, got {type(v).__name__} {v!r}")
        if key in ("route", "outages_h"):
            out = []
            for i, p in enumerate(v):
                if not isinstance(p, list) or len(p) != 2:
                    raise _err(f"{full}[{i}]", f"expected a pair [a, b], got {p!r}")
                out.append([_check_number(f"{full}[{i}]", x) for x in p])
            return out
        n = _VEC_LEN.get(key)
        if n is not None and len(v) != n:
            raise _err(full, f"expected {n} numbers, got {len(v)}")
        return [_check_number(f"{full}[{i}]", x) for i, x in enumerate(v)]
    return v


def _build_section(section: str, cls: type, raw: dict, base: dict | None = None) -> Any:
    if not isinstance(raw, dict):
        raise _err(section, f"expected a table [{section}], got {type(raw).__name__}")
    defaults = cls()
    values = dict(base or {})
    known = {f.name for f in dataclasses.fields(cls)}
    for key, v in raw.items():
        if key not in known:
            close = difflib.get_close_matches(key, sorted(known), n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(close)}?" if close else ""
            raise _err(f"{section}.{key}", f"unknown key (known: {', '.join(sorted(known))}){hint}")
        values[key] = _coerce(section, key, v, getattr(defaults, key))
    return cls(**values)


def from_dict(data: dict, name: str = "scenario", seed: int | None = None) -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML)."""
    data = dict(data)
    meta = _scenario_meta(data.pop("scenario", {}), name, seed)
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise _err(sorted(unknown)[0], f"unknown section (known: {', '.join(SECTIONS)})")
    secs: dict[str, Any] = {}
    for sec, cls in SECTIONS.items():
        raw = data.get(sec, {})
        base = None
        if sec in ("gyro", "accel"):
            presets = GYRO_PRESETS if sec == "gyro" else ACCEL_PRESETS
            pname = raw.get("preset", "perfect") if isinstance(raw, dict) else "perfect"
            if not isinstance(pname, str):
                raise _err(f"{sec}.preset", f"expected a string, got {type(pname).__name__} {pname!r}")
            if pname not in presets:
                raise _err(f"{sec}.preset", f"expected one of {', '.join(presets)}; got {pname!r}")
            base = {"preset": pname, **presets[pname]}
        secs[sec] = _build_section(sec, cls, raw, base)
    if secs["fixes"].vertical_sigma_m is None:  # resolved, so the log's scenario says what was used
        secs["fixes"].vertical_sigma_m = VERTICAL_TO_HORIZONTAL * float(secs["fixes"].sigma_m)
    sc = Scenario(**secs, name=meta["name"], seed=meta["seed"])
    validate(sc)
    return sc


def _scenario_meta(raw: Any, name: str, seed: int | None) -> dict:
    """The ``[scenario]`` table: ``name`` (string) and ``seed`` (integer >= 0, what
    :func:`numpy.random.default_rng` takes); the ``seed`` argument overrides the file's."""
    if not isinstance(raw, dict):
        raise _err("scenario", f"expected a table [scenario], got {type(raw).__name__}")
    unknown = sorted(set(raw) - {"name", "seed"})
    if unknown:
        raise _err(f"scenario.{unknown[0]}", "unknown key (known: name, seed)")
    nm = raw.get("name", name)
    if not isinstance(nm, str):
        raise _err("scenario.name", f"expected a string, got {type(nm).__name__} {nm!r}")
    sd = raw.get("seed", 0) if seed is None else seed
    key = "scenario.seed" if seed is None else "seed"
    if isinstance(sd, bool) or not isinstance(sd, numbers.Integral):
        raise _err(key, f"expected a whole number >= 0, got {type(sd).__name__} {sd!r}")
    if sd < 0:
        raise _err(key, f"expected a whole number >= 0, got {sd}")
    return {"name": nm, "seed": int(sd)}


def validate(sc: Scenario) -> None:
    """Check values for physical sense; raises :class:`ScenarioError` naming the key."""
    v = sc.voyage
    if not (isinstance(v.duration_h, float) and math.isfinite(v.duration_h)):
        raise _err("voyage.duration_h", "is required (voyage length in hours)")
    if v.duration_h <= 0:
        raise _err("voyage.duration_h", f"expected > 0, got {v.duration_h}")
    if not v.route:
        raise _err("voyage.route", "expected at least one [lat_deg, lon_deg] point")
    for i, (lat, lon) in enumerate(v.route):
        if not -90.0 <= lat <= 90.0:
            raise _err(f"voyage.route[{i}]", f"latitude {lat} deg is outside [-90, 90]")
        if not -360.0 <= lon <= 360.0:
            raise _err(f"voyage.route[{i}]", f"longitude {lon} deg is outside [-360, 360]")
    for i in range(len(v.route) - 1):
        a, b = v.route[i], v.route[i + 1]
        if abs(a[0] - b[0]) < 1e-9 and abs(((a[1] - b[1]) + 180) % 360 - 180) < 1e-9:
            raise _err(f"voyage.route[{i + 1}]", "repeats the previous waypoint")
    speeds = v.speed_kn if isinstance(v.speed_kn, list) else [v.speed_kn]
    n_legs = max(len(v.route) - 1, 1)
    if isinstance(v.speed_kn, list) and len(speeds) not in (1, n_legs):
        raise _err("voyage.speed_kn", f"expected one speed or one per leg ({n_legs}), got {len(speeds)}")
    if any(s < 0 or s > 60 for s in speeds):
        raise _err("voyage.speed_kn", f"expected speeds in [0, 60] kn, got {speeds}")
    if len(v.route) > 1 and any(s <= 0 for s in speeds):
        raise _err("voyage.speed_kn", "a route with more than one point needs positive speeds")
    if len(v.route) == 1 and abs(v.route[0][0]) > 90 - 1e-9:
        raise _err("voyage.route", "a stationary ship exactly at a pole has no defined heading")
    for key in ("turn_rate_dps", "accel_mps2"):
        if getattr(v, key) <= 0:
            raise _err(f"voyage.{key}", f"expected > 0, got {getattr(v, key)}")
    if v.depth_m < 0:
        raise _err("voyage.depth_m", f"expected >= 0 (depth below sea level), got {v.depth_m}")
    try:
        sc.start_ns
    except ValueError as e:
        raise _err("voyage.start", f"expected an ISO 8601 time such as 2026-06-01T00:00:00Z ({e})") from None
    for key in ("roll_period_s", "pitch_period_s", "yaw_period_s", "heave_period_s"):
        if getattr(sc.sea, key) <= 0:
            raise _err(f"sea.{key}", f"expected > 0, got {getattr(sc.sea, key)}")
    for key in ("roll_amp_deg", "pitch_amp_deg", "yaw_amp_deg", "heave_amp_m"):
        if getattr(sc.sea, key) < 0:
            raise _err(f"sea.{key}", f"expected >= 0, got {getattr(sc.sea, key)}")
    if abs(sc.sea.pitch_amp_deg) >= 60:
        raise _err("sea.pitch_amp_deg", "expected < 60 deg")
    ins = sc.ins
    if ins.type not in IMPLEMENTED_INS:
        raise _err("ins.type", f"{ins.type!r} is not simulated yet; available: {', '.join(IMPLEMENTED_INS)}")
    if not 1.0 <= ins.rate_hz <= 2000.0:
        raise _err("ins.rate_hz", f"expected 1 to 2000 Hz, got {ins.rate_hz}")
    if abs(1e9 / ins.rate_hz - round(1e9 / ins.rate_hz)) > 1e-6 or abs(10.0 * ins.rate_hz - round(10.0 * ins.rate_hz)) > 1e-9:
        raise _err("ins.rate_hz", f"{ins.rate_hz} Hz: the sample interval must be a whole number of ns and divide 10 s")
    ratio = ins.rate_hz / ins.nav_rate_hz if ins.nav_rate_hz > 0 else math.inf
    if not math.isfinite(ratio) or ins.nav_rate_hz > ins.rate_hz or abs(ratio - round(ratio)) > 1e-9:
        raise _err("ins.nav_rate_hz", f"expected a divisor of ins.rate_hz ({ins.rate_hz} Hz), got {ins.nav_rate_hz}")
    for key in ("rotation_period_s", "rotation_move_s", "height_tau_s"):
        if getattr(ins, key) <= 0:
            raise _err(f"ins.{key}", f"expected > 0, got {getattr(ins, key)}")
    f = sc.fixes
    if f.interval_h <= 0:
        raise _err("fixes.interval_h", f"expected > 0, got {f.interval_h}")
    if f.sigma_m < 0:
        raise _err("fixes.sigma_m", f"expected >= 0, got {f.sigma_m}")
    if f.vertical_sigma_m is not None and f.vertical_sigma_m < 0:
        raise _err("fixes.vertical_sigma_m", f"expected >= 0, got {f.vertical_sigma_m}")
    if not 0.0 <= f.outlier_rate <= 1.0:
        raise _err("fixes.outlier_rate", f"expected a probability in [0, 1], got {f.outlier_rate}")
    for i, (a, b) in enumerate(f.outages_h):
        if not a < b:
            raise _err(f"fixes.outages_h[{i}]", f"expected start < end, got [{a}, {b}]")
    if sc.reset.gate_m <= 0:
        raise _err("reset.gate_m", f"expected > 0, got {sc.reset.gate_m}")
    for sec, key in (("log", "rate_hz"), ("heading", "rate_hz"), ("height", "rate_hz")):
        if getattr(getattr(sc, sec), key) <= 0:
            raise _err(f"{sec}.{key}", "expected > 0")
    for sec, key in (("log", "sigma_mps"), ("heading", "sigma_deg"), ("height", "sigma_m")):
        if getattr(getattr(sc, sec), key) < 0:
            raise _err(f"{sec}.{key}", "expected >= 0")
    g, a = sc.gyro, sc.accel
    for key in ("bias_sigma_degph", "arw_deg_rth", "markov_sigma_degph", "rrw_degph_rth", "quantum_arcsec",
                "lock_in_degph", "dither_arw_deg_rth"):
        if getattr(g, key) < 0:
            raise _err(f"gyro.{key}", f"expected >= 0, got {getattr(g, key)}")
    for key in ("bias_sigma_ug", "vrw_ug_rthz", "markov_sigma_ug", "quantum_mps"):
        if getattr(a, key) < 0:
            raise _err(f"accel.{key}", f"expected >= 0, got {getattr(a, key)}")
    for sec, obj in (("gyro", g), ("accel", a)):
        if obj.markov_tau_h <= 0:
            raise _err(f"{sec}.markov_tau_h", f"expected > 0, got {obj.markov_tau_h}")
    if g.harmonic_period_h <= 0:
        raise _err("gyro.harmonic_period_h", "expected > 0")
    if g.model == "esg" and ins.type != "esg":
        raise _err("gyro.model", f"electrostatic gyros ('esg') are unconstrained rotors read optically: only the esg INS "
                                 f"uses them, not a {ins.type} INS")
    _validate_esg(sc)
    if g.model != "rlg" and ins.type == "strapdown":
        raise _err("gyro.model", f"a strapdown INS uses ring laser gyros ('rlg'), not {g.model!r}")
    if g.model != "floated":
        for key in ("mass_unbalance_degph_per_g", "anisoelastic_degph_per_g2"):
            if any(getattr(g, key)):
                raise _err(f"gyro.{key}", f"applies to floated gyros (gyro.model = 'floated'), not {g.model!r}")
    if ins.type == "strapdown" and any(g.torquer_scale_factor_ppm):
        raise _err("gyro.torquer_scale_factor_ppm", "a strapdown INS has no torqued gyros; use gyro.scale_factor_ppm")
    if ins.type in PLATFORM_INS:
        if g.lock_in_degph > 0 and not g.dither:
            raise _err("gyro.lock_in_degph", "an undithered laser gyro is locked in at a platform's Earth-rate "
                                             "torquing rates; set gyro.dither = true or use gyro.model = 'floated'")
        if ins.type != "semi_analytic" and any(g.torquer_scale_factor_ppm):
            raise _err("gyro.torquer_scale_factor_ppm", f"the gyros of a {ins.type} INS sit on an untorqued platform")
        if ins.rotation != "none":
            raise _err("ins.rotation", "rotation modulation is a strapdown technique; a gimballed platform is not indexed here")
    if not a.natural_freq_hz > 0:
        raise _err("accel.natural_freq_hz", f"expected a natural frequency > 0 Hz, got {a.natural_freq_hz}")
    if a.damping_ratio < 0:
        raise _err("accel.damping_ratio", f"expected a damping ratio >= 0, got {a.damping_ratio}")
    if a.model == "axial" and a.damping_ratio == 0:
        raise _err("accel.damping_ratio", "an undamped axial accelerometer rings for ever; expected > 0")
    if a.model != "pendulous" and any(a.cross_coupling_ug_per_g2):
        raise _err("accel.cross_coupling_ug_per_g2", f"applies to pendulous accelerometers, not {a.model!r}")
    if not a.string_f0_hz > 0:
        raise _err("accel.string_f0_hz", f"expected > 0 Hz, got {a.string_f0_hz}")
    if not a.string_scale_hz_per_g > 0:
        raise _err("accel.string_scale_hz_per_g", f"expected > 0 Hz/g, got {a.string_scale_hz_per_g}")
    if a.model == "string" and 2.0 * a.string_scale_hz_per_g / a.string_f0_hz * 20.0 >= 1.0:
        raise _err("accel.string_scale_hz_per_g", f"{a.string_scale_hz_per_g} Hz/g on a {a.string_f0_hz} Hz string "
                                                  "slackens a string below 20 g; expected 2 S / f0 < 1/20 per g")
    for key in ("pickoff_noise_arcsec", "encoder_noise_arcsec", "encoder_quantum_arcsec"):
        if getattr(ins, key) < 0:
            raise _err(f"ins.{key}", f"expected >= 0, got {getattr(ins, key)}")
    _validate_encoders(ins)
    r = sc.reset
    if r.vel_sigma_mps < 0:
        raise _err("reset.vel_sigma_mps", f"expected >= 0, got {r.vel_sigma_mps}")
    if r.damping_ratio < 0:
        raise _err("reset.damping_ratio", f"expected a damping ratio >= 0, got {r.damping_ratio}")
    if r.damping_k2 < 0:
        raise _err("reset.damping_k2", f"expected K2 >= 0, got {r.damping_k2}")
    if r.damping and not sc.log.enabled:
        raise _err("reset.damping", "velocity damping needs a log: set log.enabled = true")
    if (ins.type in LEVEL_PLATFORM_INS or ins.type == "esg") and ins.azimuth == "north":
        top = route_max_abs_lat_deg(v.route, v.track)
        if top > NORTH_POINTING_MAX_LAT_DEG:
            raise _err("ins.azimuth", f"a north-pointing platform cannot follow this route: it reaches {top:.3f} deg "
                                      f"latitude, beyond {NORTH_POINTING_MAX_LAT_DEG} deg, where the azimuth torquing "
                                      "rate V_E tan(lat)/R grows without bound; use ins.azimuth = 'free' or 'wander'")


ESG_MIN_SPIN_SEPARATION_DEG = 20.0
"""Smallest angle between the two ESG spin axes: closer axes make the readout geometry ill-posed."""


def _validate_esg(sc: Scenario) -> None:
    """The ESG keys: gyro.model and ins.type agree, rate-gyro keys are off for free rotors and the
    ESG keys are off for every other gyro, and the rotor and pick-off settings make sense."""
    g, ins = sc.gyro, sc.ins
    if ins.type == "esg" and g.model != "esg":
        raise _err("gyro.model", f"the esg INS runs on free electrostatic gyros: set gyro.model = 'esg' (or gyro.preset "
                                 f"= 'esg_typical'), not {g.model!r}")
    if g.model == "esg":
        for key in RATE_GYRO_KEYS:
            v = getattr(g, key)
            if (any(v) if isinstance(v, list) else v):
                raise _err(f"gyro.{key}", "applies to rate gyros; a free rotor read optically (gyro.model = 'esg') has "
                                          "none: use the esg_* drift keys, rrw_degph_rth and markov_sigma_degph")
        for key in ESG_SIGMA_KEYS:
            if getattr(g, key) < 0:
                raise _err(f"gyro.{key}", f"expected >= 0, got {getattr(g, key)}")
    else:
        for key in ESG_COEF_KEYS + ESG_SIGMA_KEYS:
            v = getattr(g, key)
            if (any(v) if isinstance(v, list) else v):
                raise _err(f"gyro.{key}", f"applies to electrostatic gyros (gyro.model = 'esg'), not {g.model!r}")
    if ins.type != "esg":
        return
    if ins.rotation != "none":
        raise _err("ins.rotation", "rotation modulation is a strapdown technique; the esg INS's rotors are free")
    for i, dec in enumerate(ins.esg_spin_dec_deg):
        if not -90.0 <= dec <= 90.0:
            raise _err(f"ins.esg_spin_dec_deg[{i}]", f"declination {dec} deg is outside [-90, 90]")
    d = [math.radians(x) for x in ins.esg_spin_dec_deg]
    a = [math.radians(x) for x in ins.esg_spin_ra_deg]
    u = [(math.cos(d[j]) * math.cos(a[j]), math.cos(d[j]) * math.sin(a[j]), math.sin(d[j])) for j in range(2)]
    sep = math.degrees(math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(u[0], u[1]))))))
    if min(sep, 180.0 - sep) < ESG_MIN_SPIN_SEPARATION_DEG:
        raise _err("ins.esg_spin_dec_deg", f"the two spin axes are {sep:.2f} deg apart; the position fix needs them at "
                                           f"least {ESG_MIN_SPIN_SEPARATION_DEG:g} deg from parallel")
    if ins.esg_pickoff_noise_arcsec < 0:
        raise _err("ins.esg_pickoff_noise_arcsec", f"expected >= 0, got {ins.esg_pickoff_noise_arcsec}")
    for i, ppm in enumerate(ins.esg_pickoff_scale_ppm):
        if abs(ppm) >= 1e4:
            raise _err(f"ins.esg_pickoff_scale_ppm[{i}]", f"expected |scale| < 10000 ppm (1 %), got {ppm}")
    if ins.esg_vel_tau_s <= 0:
        raise _err("ins.esg_vel_tau_s", f"expected > 0, got {ins.esg_vel_tau_s}")
    if sc.reset.at_fixes or sc.reset.damping:
        raise _err("reset.at_fixes" if sc.reset.at_fixes else "reset.damping",
                   "the esg INS computes its position from the spin axes and the vertical; it has no Schuler loop to "
                   "reset or damp (its drift is calibrated from fixes by the smoother)")
    if any(sc.init.att_error_deg[:2]):
        raise _err("init.att_error_deg", "the esg INS takes its level from its accelerometers: only a heading error "
                                         "(the third value) can be set")
    if sc.init.pos_error_ned_m[2]:
        raise _err("init.pos_error_ned_m", "the esg INS takes its height from the height reference: the down "
                                           "component must be 0")


ENCODER_MAX_STEP_DEG = 90.0
"""Largest table turn between two encoder readings: readers unwrap angles across whole turns, which
needs well under 180 deg between readings."""


def _validate_encoders(ins: InsCfg) -> None:
    """The rotation table's encoder keys (checked for every scenario, used only with rotation)."""
    r = ins.encoder_rate_hz
    if not 0.0 < r <= 2000.0:
        raise _err("ins.encoder_rate_hz", f"expected 0 to 2000 Hz, got {r}")
    if abs(1e9 / r - round(1e9 / r)) > 1e-6:
        raise _err("ins.encoder_rate_hz", f"{r} Hz: the reading interval must be a whole number of ns")
    if ins.encoder_quantum_arcsec > 3600.0:
        raise _err("ins.encoder_quantum_arcsec",
                   f"expected at most 3600 arcsec (1 deg), got {ins.encoder_quantum_arcsec}")
    for i, ppm in enumerate(ins.encoder_scale_ppm):
        if abs(ppm) >= 1e4:
            raise _err(f"ins.encoder_scale_ppm[{i}]", f"expected |scale| < 10000 ppm (1 %), got {ppm}")
    if ins.rotation != "none":
        step = Modulation(ins.rotation, ins.rotation_period_s, ins.rotation_move_s).peak_rate_radps() / r
        if math.degrees(step) > ENCODER_MAX_STEP_DEG:
            raise _err("ins.encoder_rate_hz",
                       f"{r} Hz is too slow for ins.rotation = {ins.rotation!r}: the table turns up to "
                       f"{math.degrees(step):.1f} deg between readings; at most {ENCODER_MAX_STEP_DEG:g} deg can be "
                       "followed across whole turns")


def route_max_abs_lat_deg(route: list, track: str = "great_circle") -> float:
    """Largest |latitude| a route's legs reach, deg (great-circle legs sampled finely; a rhumb
    line's latitude is monotonic, so its end points bound it)."""
    pts = [(float(a), float(b)) for a, b in route]
    top = max(abs(p[0]) for p in pts)
    if track != "great_circle":
        return top
    d = math.pi / 180.0
    for (la0, lo0), (la1, lo1) in zip(pts[:-1], pts[1:]):
        u0 = (math.cos(la0 * d) * math.cos(lo0 * d), math.cos(la0 * d) * math.sin(lo0 * d), math.sin(la0 * d))
        u1 = (math.cos(la1 * d) * math.cos(lo1 * d), math.cos(la1 * d) * math.sin(lo1 * d), math.sin(la1 * d))
        for k in range(1, 2000):
            s = k / 2000.0
            p = [(1 - s) * a + s * b for a, b in zip(u0, u1)]
            nrm = math.sqrt(sum(x * x for x in p))
            if nrm > 0:
                top = max(top, abs(math.degrees(math.asin(max(-1.0, min(1.0, p[2] / nrm))))))
    return top


def load(source: str | Path, seed: int | None = None, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario from a TOML path or a built-in name (``datasets/scenarios/NAME.toml``).

    ``overrides`` are dotted keys (``{"ins.type": "esg"}``) set in the file's tables before it is
    validated, so a file written for the overriding INS type loads (``ins-fg simulate --ins``).

    Raises
    ------
    ScenarioError
        If the file is missing, is not valid TOML, or fails validation.
    """
    p = Path(source)
    if not p.suffix and not p.exists():
        cand = SCENARIO_DIR / f"{source}.toml"
        if not cand.exists():
            names = sorted(x.stem for x in SCENARIO_DIR.glob("*.toml"))
            raise ScenarioError(f"scenario {source!r}: no such file or built-in scenario (built-in: {', '.join(names)})")
        p = cand
    if not p.is_file():
        raise ScenarioError(f"scenario {str(source)!r}: no such file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario {p}: invalid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(f"scenario {p}: not a text file ({e})") from None
    for k, v in (overrides or {}).items():
        sec, key = k.split(".", 1)
        if not isinstance(data.get(sec, {}), dict):
            raise _err(sec, f"expected a table [{sec}], got {type(data[sec]).__name__}")
        data.setdefault(sec, {})[key] = v
    return from_dict(data, name=p.stem, seed=seed)


def loads(text: str, name: str = "scenario", seed: int | None = None) -> Scenario:
    """Load a scenario from TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario {name}: invalid TOML: {e}") from None
    return from_dict(data, name=name, seed=seed)


def with_overrides(sc: Scenario, **over: Any) -> Scenario:
    """A copy with dotted-key overrides, e.g. ``with_overrides(sc, **{"voyage.duration_h": 6})``;
    re-validated."""
    d = sc.to_dict()
    for k, v in over.items():
        sec, key = k.split(".", 1)
        d.setdefault(sec, {})[key] = v
    seed = d["scenario"]["seed"]
    # presets were expanded already: rebuilding must not re-apply them over explicit values
    return from_dict(d, name=sc.name, seed=seed)


_DUR = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(d|h|min|m|s)?\s*$")


def parse_duration_s(text: str, default_unit: str = "h") -> float:
    """Parse ``'1h'``, ``'30min'``, ``'10s'``, ``'2d'`` (a bare number takes ``default_unit``), s."""
    m = _DUR.match(str(text))
    if not m:
        raise ScenarioError(f"duration {text!r}: expected a number with a unit such as 10s, 30min, 1h or 2d")
    unit = m.group(2) or default_unit
    mult = {"d": 86400.0, "h": 3600.0, "min": 60.0, "m": 60.0, "s": 1.0}[unit]
    val = float(m.group(1)) * mult
    if not val > 0:
        raise ScenarioError(f"duration {text!r}: expected > 0")
    return val
