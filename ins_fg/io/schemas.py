"""JSON schemas of the log's JSON topics, in one registry.

Every JSON channel the :class:`ins_fg.io.mcap_log.LogWriter` opens registers the schema named
here (MCAP schema encoding ``jsonschema``), so that Foxglove and any JSON-schema validator know
the type, unit and array length of every field. ``tests/test_schemas.py`` validates every
message of a simulated log and of a smoother solution against the schema its channel declares,
whatever topics appear.

To add a topic type: add an entry to :data:`SCHEMAS` built with :func:`record` (fields listed
once, with their unit in the description) and write it with ``LogWriter.write_json(topic,
name, ...)``. To add a field to an existing type: add it to the ``optional`` (or ``required``)
mapping of that entry. Fields not listed are allowed (``additionalProperties`` is left open, as
in Foxglove's own schemas) but carry no type, so list them.

``foxglove.LocationFix`` is Foxglove's message; :data:`LOCATION_FIX_SCHEMA` is a stricter form of
the schema Foxglove publishes (``datasets/foxglove/LocationFix.json``, kept verbatim): the same
fields, all required, with the covariance type restricted to Foxglove's four values.
"""
from __future__ import annotations

from typing import Any

Schema = dict[str, Any]


def num(description: str, **kw) -> Schema:
    """A number field (JSON ``number``; NaN is written by Python's ``json`` as ``NaN``)."""
    return {"type": "number", "description": description, **kw}


def vec(n: int, description: str) -> Schema:
    """An array of exactly ``n`` numbers."""
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": description}


def record(title: str, description: str, required: dict[str, Schema], optional: dict[str, Schema] | None = None) -> Schema:
    """A JSON-schema object with the ``required`` fields (all present) and ``optional`` ones."""
    props = {**required, **(optional or {})}
    return {"title": title, "description": description, "type": "object", "properties": props,
            "required": list(required)}


T_S = num("time since the voyage start, s")

NAV_SCHEMA = record(
    "ins_fg.NavSolution", "A navigation solution: position, velocity and attitude (truth, INS output or smoothed).",
    {"t_s": T_S,
     "lat_deg": num("geodetic latitude (WGS-84), deg", minimum=-90.0, maximum=90.0),
     "lon_deg": num("longitude, deg", minimum=-180.0, maximum=180.0),
     "height_m": num("height above the WGS-84 ellipsoid, m"),
     "vel_ned_mps": vec(3, "velocity north, east, down, m/s"),
     "rpy_deg": vec(3, "roll, pitch, true heading, deg")},
    {"pos_sigma_ned_m": vec(3, "1-sigma position north, east, down, m (solutions)"),
     "vel_sigma_ned_mps": vec(3, "1-sigma velocity north, east, down, m/s (solutions)"),
     "rpy_sigma_deg": vec(3, "1-sigma roll, pitch, heading, deg (solutions)")})

LOCATION_FIX_SCHEMA = record(
    "foxglove.LocationFix", "A position fix in Foxglove's LocationFix form (opens on Foxglove's map panel).",
    {"timestamp": {"type": "object", "title": "time", "description": "Unix time of the fix",
                   "properties": {"sec": {"type": "integer", "minimum": 0},
                                  "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                   "required": ["sec", "nsec"]},
     "frame_id": {"type": "string", "description": "fix kind (gnss, celestial, radio, radar, solution, ...)"},
     "latitude": num("geodetic latitude (WGS-84), deg", minimum=-90.0, maximum=90.0),
     "longitude": num("longitude, deg", minimum=-180.0, maximum=180.0),
     "altitude": num("height above the WGS-84 ellipsoid, m"),
     "position_covariance": vec(9, "position covariance, row-major East, North, Up, m^2"),
     "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3],
                                  "description": "0 unknown, 1 approximated, 2 diagonal known, 3 known"}})

SCHEMAS: dict[str, Schema] = {
    "ins_fg.NavSolution": NAV_SCHEMA,
    "foxglove.LocationFix": LOCATION_FIX_SCHEMA,
    "ins_fg.FixTruth": record(
        "ins_fg.FixTruth", "The simulated error of a fix (simulated logs only).",
        {"t_s": T_S, "outlier": {"type": "boolean", "description": "a gross outlier was injected"},
         "error_ned_m": vec(3, "fix minus true position, north, east, down, m")}),
    "ins_fg.LogSpeed": record(
        "ins_fg.LogSpeed", "Speed through the water from a ship's log.",
        {"t_s": T_S, "kind": {"type": "string", "description": "em or doppler"},
         "vel_fwd_mps": num("speed along the hull's forward axis, m/s"),
         "vel_stbd_mps": {"type": ["number", "null"], "description": "speed to starboard, m/s (null for an EM log)"},
         "sigma_mps": num("1-sigma of each component, m/s", minimum=0.0)}),
    "ins_fg.Heading": record(
        "ins_fg.Heading", "True heading from a gyrocompass or another heading sensor.",
        {"t_s": T_S, "kind": {"type": "string", "description": "heading source, e.g. gyrocompass"},
         "heading_deg": num("true heading, deg"), "sigma_deg": num("1-sigma, deg", minimum=0.0)}),
    "ins_fg.Depth": record(
        "ins_fg.Depth", "Depth below the sea surface from a depth gauge.",
        {"t_s": T_S, "depth_m": num("depth, m (positive down)"), "sigma_m": num("1-sigma, m", minimum=0.0)}),
    "ins_fg.Sounder": record(
        "ins_fg.Sounder", "Water depth from an echo sounder (NMEA DPT): below the transducer, not the vehicle's depth.",
        {"t_s": T_S, "depth_below_transducer_m": num("water depth below the transducer, m", minimum=0.0),
         "transducer_offset_m": {"type": ["number", "null"],
                                 "description": "DPT offset, m: positive transducer to waterline, negative transducer to keel"},
         "depth_below_surface_m": {"type": ["number", "null"],
                                   "description": "depth below the surface = depth + positive offset, m (null otherwise)"},
         "sigma_m": num("1-sigma, m", minimum=0.0)}),
    "ins_fg.RateOfTurn": record(
        "ins_fg.RateOfTurn", "Rate of turn (NMEA ROT).",
        {"t_s": T_S, "rot_degpmin": num("rate of turn, deg/min (negative: bow turns to port)")}),
    "ins_fg.TableAngles": record(
        "ins_fg.TableAngles", "Rotation-table gimbal angles of a rotation-modulated strapdown IMU "
        "(C_bs = rot_z(alpha) or rot_z(alpha) @ rot_x(beta)).",
        {"t_s": T_S, "mode": {"type": "string", "description": "rotation mode"},
         "angles_deg": {"type": "array", "items": {"type": "number"}, "minItems": 1, "maxItems": 2,
                        "description": "gimbal angles [alpha] or [alpha, beta], deg (not wrapped)"}}),
    "ins_fg.ImuErrors": record(
        "ins_fg.ImuErrors", "Estimated IMU errors and aiding-sensor states of a smoothed solution, at each node.",
        {"t_s": T_S,
         "gyro_bias_degph": vec(3, "gyro bias in sensor axes, deg/h"),
         "gyro_bias_sigma_degph": vec(3, "1-sigma of the gyro bias, deg/h"),
         "accel_bias_ug": vec(3, "accelerometer bias in sensor axes, micro-g"),
         "accel_bias_sigma_ug": vec(3, "1-sigma of the accelerometer bias, micro-g")},
        {"current_ned_mps": vec(2, "water current north, east, m/s (with a log)"),
         "current_sigma_ned_mps": vec(2, "1-sigma of the water current, m/s"),
         "log_scale_ppm": num("log scale-factor error, ppm"),
         "log_scale_sigma_ppm": num("1-sigma of the log scale-factor error, ppm")}),
    "ins_fg.InsErrors": record(
        "ins_fg.InsErrors", "Estimated errors and drifts of an INS (its output minus the truth) at each node of an "
        "INS-output smoothing; see docs/ins_output_smoothing.md.",
        {"t_s": T_S,
         "dr_ned_m": vec(3, "position error, NED, m (down: minus the height error)"),
         "dr_sigma_ned_m": vec(3, "1-sigma of the position error, m"),
         "dv_ned_mps": vec(3, "velocity error, NED, m/s"),
         "dv_sigma_ned_mps": vec(3, "1-sigma of the velocity error, m/s"),
         "phi_ned_arcsec": vec(3, "vertical (north, east) and azimuth (down) errors of the indicated level frame, arcsec"),
         "phi_sigma_ned_arcsec": vec(3, "1-sigma of phi, arcsec"),
         "heading_error_deg": num("heading error (INS minus true), deg"),
         "heading_error_sigma_deg": num("1-sigma of the heading error, deg"),
         "gyro_drift_degph": vec(3, "gyro drift in gyro-platform axes (constant, harmonic, Markov, random walk), deg/h"),
         "gyro_drift_sigma_degph": vec(3, "1-sigma of the gyro drift, deg/h"),
         "accel_bias_ug": vec(3, "accelerometer bias in accelerometer-platform axes, micro-g"),
         "accel_bias_sigma_ug": vec(3, "1-sigma of the accelerometer bias, micro-g")}),
    "ins_fg.InsState": record(
        "ins_fg.InsState", "Internal state of a simulated platform INS (truth); see docs/log_format.md.",
        {"t_s": T_S,
         "phi_ned_rad": vec(3, "indicated level frame against the true NED frame, rad"),
         "psi_ned_rad": vec(3, "true platform against the computer's model of it, rad"),
         "gyro_error_degph": vec(3, "gyro error in gyro-platform axes, deg/h"),
         "accel_error_ug": vec(3, "accelerometer error in accelerometer-platform axes, micro-g")},
        {"wander_deg": num("azimuth of the computer's level x axis from its north, deg (level types)")}),
    "ins_fg.InsReset": record(
        "ins_fg.InsReset", "A reset of the INS at a fix and the correction it applied; see docs/log_format.md.",
        {"t_s": T_S,
         "kind": {"type": "string", "enum": ["position", "full"], "description": "position or full reset"},
         "accepted": {"type": "boolean", "description": "applied (the fix passed the gate) or refused"},
         "dpos_ned_m": vec(3, "position correction, after minus before, north, east (NED at the INS position "
                              "before) and minus the height change, m"),
         "dvel_ned_mps": vec(3, "ECEF velocity correction, after minus before, in NED at the INS position "
                                "after, m/s")}),
    "ins_fg.EsgReadout": record(
        "ins_fg.EsgReadout", "Raw readouts of an ESG INS (two free rotors on a level platform); see docs/esg.md.",
        {"t_s": T_S,
         "pickoff_az_deg": vec(2, "optical pick-off azimuth of each spin axis about its case axis, rotor 1 and 2, deg"),
         "pickoff_el_deg": vec(2, "optical pick-off elevation of each spin axis from its case equator, rotor 1 and 2, deg"),
         "spin_case_1": vec(3, "rotor 1 spin axis read in case (= platform) axes, unit vector"),
         "spin_case_2": vec(3, "rotor 2 spin axis read in case (= platform) axes, unit vector"),
         "down_platform": vec(3, "indicated down (level reference from the accelerometers) in platform axes, unit vector"),
         "wander_deg": num("platform azimuth: angle from north to the platform x axis, positive east, deg"),
         "sidereal_angle_deg": num("Greenwich sidereal angle used by the computer, deg in [0, 360)")}),
    "ins_fg.EsgTruth": record(
        "ins_fg.EsgTruth", "True spin axes and drift of a simulated ESG INS (simulated logs only).",
        {"t_s": T_S,
         "spin_inertial_1": vec(3, "rotor 1 true spin axis in inertial axes (equator and equinox of the voyage start), unit"),
         "spin_inertial_2": vec(3, "rotor 2 true spin axis in inertial axes, unit"),
         "spin_case_1": vec(3, "rotor 1 true spin axis in case axes, unit"),
         "spin_case_2": vec(3, "rotor 2 true spin axis in case axes, unit"),
         "drift_case_degph_1": vec(3, "rotor 1 spin-axis velocity ds/dt in case axes (the drift model), deg/h"),
         "drift_case_degph_2": vec(3, "rotor 2 spin-axis velocity ds/dt in case axes, deg/h"),
         "f_case_mps2": vec(3, "true specific force in case axes, m/s^2"),
         "accel_error_platform_mps2": vec(3, "accelerometer error in platform axes, m/s^2")}),
}
"""JSON schemas by schema name (the name the writer registers and the channel declares)."""


def schema(name: str) -> Schema:
    """The JSON schema registered under ``name``.

    Raises
    ------
    KeyError
        With a message that names the registry to extend.
    """
    try:
        return SCHEMAS[name]
    except KeyError:
        raise KeyError(f"no JSON schema named {name!r} in ins_fg.io.schemas.SCHEMAS (known: {sorted(SCHEMAS)}); "
                       "add one there") from None
