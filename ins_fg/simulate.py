"""The forward simulator: scenario -> truth -> sensors -> INS -> voyage log.

Data flow one way, block by block (one hour of samples at a time, so memory stays bounded on
month-long voyages): the true trajectory gives ideal increments, the sensor models corrupt them,
the log encoding quantises them (the INS computes from exactly what the log holds), the INS
integrates them, and truth, INS output, IMU samples and aiding measurements go into the MCAP
log in time order.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from . import __version__, aiding, frames, imu
from .errors import ScenarioError
from .ins import strapdown
from .ins.platform import PlatformINS, damping_gains
from .io.mcap_log import Q_DTHETA_RAD, Q_DV_MPS, CountEncoder, LogWriter, MemoryLog, VoyageLog
from .modulation import EncoderModel, Modulation, TableEncoders
from .scenario import LEVEL_PLATFORM_INS, NORTH_POINTING_MAX_LAT_DEG, PLATFORM_INS, Scenario
from .sensors import build_accel, build_gyro
from .units import ARCSEC, DEG, PPM
from .voyage import Route, SeaState, Trajectory, generate

BLOCK_S = 3600.0


@dataclass
class NavOutput:
    """Navigation output at times ``t_ns`` (integer ns since start)."""

    t_ns: NDArray
    r_e_m: NDArray
    v_e_mps: NDArray
    C_eb: NDArray

    def geodetic(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """lat_deg, lon_deg, height_m, vel_ned_mps (n, 3), rpy_deg (n, 3) with heading in [0, 360)."""
        lat, lon, h = frames.lla_from_ecef(self.r_e_m)
        C_en = frames.C_en(lat, lon)
        v_n = np.einsum("nji,nj->ni", C_en, self.v_e_mps)
        rpy = frames.rpy_from_C_nb(np.einsum("nji,njk->nik", C_en, self.C_eb)) / DEG
        rpy[:, 2] %= 360.0
        return lat / DEG, lon / DEG, h, v_n, rpy


@dataclass
class SimulationResult:
    """What :func:`simulate` returns: truth and INS output at the nav rate, fixes, a summary."""

    scenario: Scenario
    truth: NavOutput
    ins: NavOutput
    fixes: aiding.Fixes
    summary: dict = field(default_factory=dict)
    ins_state: dict | None = None
    """Platform types: the ``/ins/state`` fields at the nav rate (``t_ns`` and arrays), else None."""
    resets: list = field(default_factory=list)
    """The ``/ins/reset`` records (see :func:`reset_records`), in time order."""
    esg: dict | None = None
    """ESG INS: ``{"t_ns", "readouts": {...}, "truth": {...}}``, the ``/ins/esg`` and ``/truth/esg``
    fields at the nav rate (arrays), else None."""
    log: VoyageLog | None = None
    """The voyage log kept in memory (``simulate(..., in_memory=...)``), as :func:`ins_fg.read_log`
    would read the written file; else None."""


def build_truth(sc: Scenario, rng: np.random.Generator) -> Trajectory:
    """The true trajectory of a scenario (sea-state phases drawn from ``rng``)."""
    v = sc.voyage
    speeds = tuple(v.speed_kn) if isinstance(v.speed_kn, list) else (v.speed_kn,)
    route = Route(tuple((float(a), float(b)) for a, b in v.route), speeds, v.heading_deg, v.track,
                  v.turn_rate_dps, v.accel_mps2, v.start_at_rest, v.depth_m)
    s = sc.sea
    sea = SeaState(s.roll_amp_deg, s.roll_period_s, s.pitch_amp_deg, s.pitch_period_s, s.yaw_amp_deg,
                   s.yaw_period_s, s.heave_amp_m, s.heave_period_s, tuple(rng.uniform(0, 2 * np.pi, 4)))
    return generate(route, sea, sc.duration_s, knot_s=10.0)


def _streams(sc: Scenario) -> dict[str, np.random.Generator]:
    """The simulator's random streams, by name, all spawned from ``scenario.seed`` in a fixed order
    (a stream added later is spawned after the older ones, so they draw as before)."""
    root = np.random.default_rng(sc.seed)
    names = ("sea", "gyro", "accel", "fix", "log", "heading", "depth")
    out = dict(zip(names, root.spawn(7)))
    out["pickoff"], out["vel_ref"] = root.spawn(2)
    (out["table"],) = root.spawn(1)
    (out["esg"],) = root.spawn(1)  # ESG INS drift and pick-offs
    (out["fix_vertical"],) = root.spawn(1)  # fix altitude errors
    return out


def truth_of(sc: Scenario) -> Trajectory:
    """The true trajectory :func:`simulate` follows for this scenario (its seed's sea-state phases)."""
    return build_truth(sc, _streams(sc)["sea"])


def fixes_of(sc: Scenario, traj: Trajectory | None = None) -> aiding.Fixes:
    """The fixes :func:`simulate` draws for this scenario, exactly (the same streams of its seed).

    Parameters
    ----------
    sc : Scenario
    traj : Trajectory, optional
        :func:`truth_of` ``(sc)`` (passed in when it is at hand: building it is the costly part).

    Notes
    -----
    The fixes depend only on the route, the seed and ``[fixes]``: a study that varies the fix
    interval can run the free-inertial INS once and take each interval's fixes from here.
    """
    st = _streams(sc)
    traj = build_truth(sc, st["sea"]) if traj is None else traj
    return aiding.generate_fixes(traj, sc.fixes, sc.dt_ns, st["fix"], st["fix_vertical"])


def _initial_ins_state(sc: Scenario, traj: Trajectory, C_bs0: NDArray) -> NDArray:
    """INS state at t = 0: the truth plus the ``[init]`` errors.

    The velocity and attitude errors are relative to the INS's own local level (at its erroneous
    position), so an initial position error alone is a pure offset and does not excite the
    Schuler loop.
    """
    st = traj.evaluate(np.array([0.0]))
    lat, lon, h = frames.lla_from_ecef(st.r_e_m[0])
    C_en_true = frames.C_en(lat, lon)
    r = st.r_e_m[0] + C_en_true @ np.asarray(sc.init.pos_error_ned_m)
    lat_i, lon_i, _ = frames.lla_from_ecef(r)
    C_en_ins = frames.C_en(lat_i, lon_i)
    v = C_en_ins @ (C_en_true.T @ st.v_e_mps[0] + np.asarray(sc.init.vel_error_ned_mps))
    rpy = frames.rpy_from_C_nb(C_en_true.T @ st.C_eb[0]) + np.asarray(sc.init.att_error_deg) * DEG
    C_eb = C_en_ins @ frames.C_nb_from_rpy(*rpy)
    return strapdown.initial_state(r, v, C_eb @ C_bs0)


def _initial_platform(sc: Scenario, traj: Trajectory, gyro, accel, rng: np.random.Generator) -> PlatformINS:
    """A platform INS at t = 0: truth plus the ``[init]`` errors (velocity in the INS's own level frame)."""
    st = traj.evaluate(np.array([0.0]))
    lat, lon, h = frames.lla_from_ecef(st.r_e_m[0])
    C_en_true = frames.C_en(lat, lon)
    r = st.r_e_m[0] + C_en_true @ np.asarray(sc.init.pos_error_ned_m)
    v_n = C_en_true.T @ st.v_e_mps[0] + np.asarray(sc.init.vel_error_ned_mps)
    damping = None
    if sc.reset.damping:
        damping = damping_gains(sc.reset.damping_ratio, sc.reset.damping_k2, float(lat))
    return PlatformINS(sc.ins.type, sc.ins.azimuth, traj, sc.dt_ns / 1e9, gyro, accel, r, v_n,
                       np.asarray(sc.init.att_error_deg) * DEG, sc.ins.height_tau_s,
                       np.asarray(sc.gyro.torquer_scale_factor_ppm, float) * PPM,
                       np.asarray(sc.ins.pickoff_bias_arcsec, float) * ARCSEC, sc.ins.pickoff_noise_arcsec * ARCSEC,
                       rng, damping)


def _check_route_for_azimuth(sc: Scenario, traj: Trajectory) -> None:
    """The sailed route (which may run on past the last waypoint) against a north-pointing platform."""
    if (sc.ins.type in LEVEL_PLATFORM_INS or sc.ins.type == "esg") and sc.ins.azimuth == "north":
        lat, _, _ = frames.lla_from_ecef(traj.p_m)
        top = float(np.abs(lat).max() / DEG)
        if top > NORTH_POINTING_MAX_LAT_DEG:
            raise ScenarioError(
                f"scenario key 'ins.azimuth': a north-pointing platform cannot follow this voyage: it reaches "
                f"{top:.3f} deg latitude, beyond {NORTH_POINTING_MAX_LAT_DEG} deg, where the azimuth torquing rate "
                "V_E tan(lat)/R grows without bound; use ins.azimuth = 'free' or 'wander'")


def _log_inputs(logm, sel: NDArray, dt_ns: int, k0: int) -> dict:
    """Log velocities whose samples fall in a block, for damping (hull axes)."""
    if logm is None or not sel.any():
        return {"idx": np.zeros(0, np.int64), "vel_b_mps": np.zeros((0, 3)), "C_eb": np.zeros((0, 3, 3))}
    t = logm["t_ns"][sel]
    vb = np.zeros((len(t), 3))
    vb[:, 0] = logm["vel_fwd_mps"][sel]
    stbd = logm["vel_stbd_mps"][sel]
    vb[:, 1] = np.where(np.isnan(stbd), 0.0, stbd)
    idx = np.maximum(t // dt_ns - 1, 0) - k0
    return {"idx": idx.astype(np.int64), "vel_b_mps": vb, "t_ns": t}


def simulate(sc: Scenario, out_path: str | Path | None = None, progress: bool = False,
             in_memory: bool | Sequence[str] = False) -> SimulationResult:
    """Run a scenario; optionally write its voyage log, or keep it in memory, or both.

    Parameters
    ----------
    sc : Scenario
        A validated scenario (:func:`ins_fg.scenario.load`).
    out_path : str or Path, optional
        MCAP file to write (atomically).
    progress : bool
        Show a progress bar on stderr.
    in_memory : bool or sequence of str
        Keep the voyage log in memory (:class:`ins_fg.io.mcap_log.MemoryLog`) and return it as
        ``result.log``: the :class:`VoyageLog` that :func:`ins_fg.read_log` gives for the file
        written to ``out_path``, without encoding or decoding it. True keeps every topic; a
        sequence of topics keeps only those (e.g. :data:`ins_fg.smoother.INPUT_TOPICS` and
        ``"/truth/nav"``: what a study smooths and scores).

    Returns
    -------
    SimulationResult
        Truth and INS solution at ``ins.nav_rate_hz``, the fixes, a summary dict, and ``log``.
    """
    t_wall = time.perf_counter()
    st = _streams(sc)
    r_gyro, r_accel, r_fix, r_log, r_head, r_depth = (st[k] for k in ("gyro", "accel", "fix", "log", "heading", "depth"))
    r_pick, r_vref, r_table, r_esg, r_fix_v = (st[k] for k in ("pickoff", "vel_ref", "table", "esg", "fix_vertical"))
    traj = build_truth(sc, st["sea"])
    _check_route_for_azimuth(sc, traj)
    platform = sc.ins.type in PLATFORM_INS
    dt_ns = sc.dt_ns
    dt = dt_ns / 1e9
    n_samples = int(round(sc.duration_s * 1e9)) // dt_ns
    out_every = int(round(sc.ins.rate_hz / sc.ins.nav_rate_hz))
    mod = Modulation(sc.ins.rotation, sc.ins.rotation_period_s, sc.ins.rotation_move_s, sc.ins.rotation_alternate) \
        if sc.ins.rotation != "none" else None
    gyro = build_gyro(sc.gyro, r_gyro)
    accel = build_accel(sc.accel, r_accel)
    fixes = aiding.generate_fixes(traj, sc.fixes, dt_ns, r_fix, r_fix_v)
    logm = aiding.generate_log(traj, sc.log, dt_ns, r_log) if sc.log.enabled else None
    head = aiding.generate_heading(traj, sc.heading, dt_ns, r_head) if sc.heading.enabled else None
    depth = aiding.generate_depth(traj, sc.height, dt_ns, r_depth) if sc.height.source == "depth_gauge" else None
    esg = _initial_esg(sc, traj, accel, r_esg, dt_ns * out_every) if sc.ins.type == "esg" else None

    C_bs0 = mod.evaluate(np.array([0.0]), traj.duration_s)[0][0] if mod else np.eye(3)
    if platform:
        pins = _initial_platform(sc, traj, gyro, accel, r_pick)
    else:
        x = _initial_ins_state(sc, traj, C_bs0)
    gains = np.array(strapdown.HeightAiding(sc.ins.height_tau_s).gains())
    full_reset = sc.reset.kind == "full"
    fix_vel_e = _fix_velocity_refs(traj, fixes, sc.reset.vel_sigma_mps, r_vref) if (sc.reset.at_fixes and full_reset) \
        else np.zeros((len(fixes.t_ns), 3))
    damp_on = sc.reset.damping
    K1, K2 = damping_gains(sc.reset.damping_ratio, sc.reset.damping_k2,
                           float(frames.lla_from_ecef(traj.p_m[0])[0])) if damp_on else (0.0, 0.0)
    vref_state = np.zeros(4)
    log_k = (logm["t_ns"] // dt_ns - 1) if (logm is not None and damp_on) else None
    enc_th, enc_v = CountEncoder(Q_DTHETA_RAD), CountEncoder(Q_DV_MPS)
    fix_idx = fixes.t_ns // dt_ns - 1  # reset after the sample that ends at the fix time
    resets_accepted = np.zeros(len(fixes.t_ns), bool)
    reset_log: list[dict] = []

    truth_parts, ins_parts, state_parts, esg_parts = [], [], [], []
    block = int(round(BLOCK_S / dt))
    block -= block % max(out_every, 100)
    block = max(block, max(out_every, 100))
    from tqdm import tqdm

    writer = bar = mem = None
    try:  # from the moment the writer exists, any exception (Ctrl-C too) discards its file
        writers = []
        if out_path is not None:
            writers.append(LogWriter(out_path, sc.start_ns))
        if in_memory is not False and in_memory is not None:
            mem = MemoryLog(sc.start_ns, None if in_memory is True else list(in_memory),
                            path=f"<in-memory log of scenario {sc.name!r}>")
            writers.append(mem)
        writer = writers[0] if len(writers) == 1 else (_Fanout(writers) if writers else None)
        table = TableEncoders(mod, EncoderModel.from_config(sc.ins), traj.duration_s, n_samples * dt_ns, r_table) \
            if (mod is not None and writer is not None) else None
        bar = tqdm(total=n_samples, unit="sample", unit_scale=True, disable=not progress, desc="simulate", leave=False)
        for k0 in range(0, n_samples, block):
            k1 = min(k0 + block, n_samples)
            kk = np.arange(k0 + 1, k1 + 1, dtype=np.int64)
            t_ns = kk * dt_ns
            t_s = t_ns / 1e9
            if depth is not None:
                j = np.clip(np.searchsorted(depth["t_ns"], t_ns, side="right") - 1, 0, None)
                h_ref = -depth["depth_m"][j]
            else:
                h_ref = np.full(len(kk), -sc.voyage.depth_m)
            sel = (fix_idx >= k0) & (fix_idx < k1) if sc.reset.at_fixes else np.zeros(len(fix_idx), bool)
            lsel = ((np.maximum(log_k, 0) >= k0) & (np.maximum(log_k, 0) < k1)) if log_k is not None else np.zeros(0, bool)
            lin = _log_inputs(logm if damp_on else None, lsel, dt_ns, k0)
            state = None
            if platform:
                if len(lin["idx"]):
                    lin["C_eb"] = traj.evaluate(lin.pop("t_ns") / 1e9).C_eb
                res_in = {"idx": (fix_idx[sel] - k0).astype(np.int64), "lat_rad": fixes.lat_rad[sel],
                          "lon_rad": fixes.lon_rad[sel], "vel_e_mps": fix_vel_e[sel], "full": full_reset,
                          "gate_m": sc.reset.gate_m}
                blk, C_eb_true = pins.run_block(k0, t_ns, h_ref, out_every, res_in, lin, Q_DTHETA_RAD, Q_DV_MPS)
                c_th, c_v = blk.counts_th, blk.counts_dv
                oi, R, V, C_eb, acc = blk.out_idx, blk.r_e_m, blk.v_e_mps, blk.C_eb, blk.accepted
                delta = blk.reset_delta
                state = blk.state
            elif esg is not None:
                oi = np.nonzero(kk % out_every == 0)[0]
                eb = esg.run_block(t_ns[oi], h_ref[oi])
                R, V, C_eb, acc, c_th = eb.r_e_m, eb.v_e_mps, eb.C_eb, np.zeros(int(sel.sum()), bool), None
                delta = np.zeros((int(sel.sum()), 9))
                esg_parts.append({"t_ns": t_ns[oi], "readouts": eb.readouts, "truth": eb.truth})
            else:
                ideal = imu.ideal_increments(traj, t_s, dt, mod)
                c_th = enc_th.encode(gyro.corrupt(ideal.dtheta_rad, t_s, dt))
                c_v = enc_v.encode(accel.corrupt(ideal.dv_mps, t_s, dt))
                dth = c_th * Q_DTHETA_RAD
                dv = c_v * Q_DV_MPS
                if len(lin["idx"]):
                    lt = lin.pop("t_ns") / 1e9
                    C_sb = np.swapaxes(mod.evaluate(lt, traj.duration_s)[0], -1, -2) if mod is not None \
                        else np.repeat(np.eye(3)[None], len(lt), 0)
                else:
                    C_sb = np.zeros((0, 3, 3))
                delta = np.zeros((int(sel.sum()), 9))
                oi, R, V, C_es, acc = strapdown.run_kernel_resets(
                    x, dth, dv, dt, h_ref, gains, (fix_idx[sel] - k0).astype(np.int64), fixes.lat_rad[sel],
                    fixes.lon_rad[sel], sc.reset.gate_m, out_every, k0 + 1, np.ascontiguousarray(fix_vel_e[sel]),
                    full_reset, damp_on, K1, K2, lin["idx"], np.ascontiguousarray(lin["vel_b_mps"]),
                    np.ascontiguousarray(C_sb), vref_state, delta)
            resets_accepted[sel] = acc
            if esg is None:
                reset_t_ns, reset_recs = reset_records((fix_idx[sel] + 1) * dt_ns, acc, delta, sc.reset.kind)
            else:  # the ESG INS takes no resets
                reset_t_ns, reset_recs = np.zeros(0, np.int64), []
            reset_log.extend(reset_recs)
            to_ns = t_ns[oi]
            if not platform and esg is None:
                if mod is not None:
                    C_bs = mod.evaluate(to_ns / 1e9, traj.duration_s)[0]
                    C_eb = C_es @ np.swapaxes(C_bs, -1, -2)
                else:
                    C_eb = C_es
            tru = traj.evaluate(to_ns / 1e9)
            truth_parts.append(NavOutput(to_ns, tru.r_e_m, tru.v_e_mps, tru.C_eb))
            ins_parts.append(NavOutput(to_ns, R, V, C_eb))
            if state is not None:
                state_parts.append({"t_ns": to_ns, **state})
            if writer is not None:
                # interleave topics minute by minute so the log is time-ordered for streaming
                geo = {"/truth/nav": truth_parts[-1].geodetic(), "/ins/nav": ins_parts[-1].geodetic()}
                step = max(int(round(60.0 / dt)), 1)
                for s0 in range(0, len(t_ns), step):
                    s1 = min(s0 + step, len(t_ns))
                    lo, hi = int(t_ns[s0]) - dt_ns, int(t_ns[s1 - 1])
                    _write_block(writer, sc, k0 == 0 and s0 == 0, lo, hi, fixes, logm, head, depth)
                    if table is not None:
                        _write_table(writer, table, hi)
                    if c_th is not None:
                        writer.write_imu(t_ns[s0:s1], c_th[s0:s1], c_v[s0:s1])
                    mr = (reset_t_ns > lo) & (reset_t_ns <= hi)
                    if mr.any():
                        writer.write_json("/ins/reset", "ins_fg.InsReset", reset_t_ns[mr],
                                          [r_ for r_, m_ in zip(reset_recs, mr) if m_])
                    m = (to_ns > lo) & (to_ns <= hi)
                    for topic, g in geo.items():
                        writer.write_nav(topic, to_ns[m], *(x[m] for x in g))
                    if state is not None:
                        writer.write_ins_state(to_ns[m], {k_: a_[m] for k_, a_ in state.items()})
                    if esg is not None:
                        _write_esg(writer, to_ns[m], esg_parts[-1], m)
            bar.update(k1 - k0)
        bar.close()
        truth = _cat(truth_parts)
        ins = _cat(ins_parts)
        summary = {
            "scenario": sc.name, "seed": sc.seed, "ins_type": sc.ins.type, "duration_h": sc.voyage.duration_h,
            "imu_samples": int(n_samples), "imu_rate_hz": sc.ins.rate_hz, "nav_samples": int(len(truth.t_ns)),
            "fixes": int(len(fixes.t_ns)), "fix_outliers": int(fixes.outlier.sum()),
            "resets_applied": int(resets_accepted.sum()) if sc.reset.at_fixes else 0,
            "resets_refused_by_gate": int((~resets_accepted[fix_idx >= 0]).sum()) if sc.reset.at_fixes else 0,
            "gyro_truth": gyro.truth(), "accel_truth": accel.truth(),
        }
        if esg is not None:
            summary["esg_truth"] = esg.truth()
        if writer is not None:
            truth_params = {"gyro": gyro.truth(), "accel": accel.truth(),
                            "sea_phases_rad": list(traj.sea.phases_rad),
                            "log_current_ned_mps": sc.log.current_ned_mps if sc.log.enabled else None}
            if esg is not None:
                truth_params["esg"] = esg.truth()
            writer.add_metadata("ins_fg.run", {
                "scenario_toml": sc.to_toml(), "seed": str(sc.seed), "ins_fg_version": __version__,
                "truth_parameters_json": json.dumps(truth_params), "start_utc": sc.voyage.start,
                "start_ns": str(sc.start_ns), "imu_dt_ns": str(dt_ns)})
            writer.close()
    except BaseException as e:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.abort(e)
        raise
    summary["wall_s"] = time.perf_counter() - t_wall
    ins_state = None
    if state_parts:
        ins_state = {k_: np.concatenate([p[k_] for p in state_parts]) for k_ in state_parts[0]}
    esg_out = None
    if esg_parts:
        esg_out = {"t_ns": np.concatenate([p["t_ns"] for p in esg_parts]),
                   **{part: {k_: np.concatenate([p[part][k_] for p in esg_parts]) for k_ in esg_parts[0][part]}
                      for part in ("readouts", "truth")}}
    return SimulationResult(sc, truth, ins, fixes, summary, ins_state, reset_log, esg_out,
                            mem.voyage_log() if mem is not None else None)


class _Fanout:
    """The same log calls to several writers (a file and an in-memory log)."""

    def __init__(self, writers: list) -> None:
        self.writers = writers

    def __getattr__(self, name: str):
        calls = [getattr(w, name) for w in self.writers]

        def call(*args, **kwargs):
            for c in calls:
                c(*args, **kwargs)

        return call

    def abort(self, exc: BaseException) -> None:
        for w in self.writers:
            w.abort(exc)


def _initial_esg(sc: Scenario, traj: Trajectory, accel, rng: np.random.Generator, out_dt_ns: int):
    """The ESG INS at t = 0 (drift coefficients drawn from the first child of ``rng``, pick-off
    noise from the second)."""
    from .ins.esg import EsgINS
    from .sensors.esg import build_esg_drift

    r_drift, r_ins = rng.spawn(2)
    drift = build_esg_drift(sc.gyro, r_drift)
    return EsgINS(traj, sc.start_ns, out_dt_ns / 1e9, drift, accel, sc.ins, sc.init.pos_error_ned_m,
                  sc.init.vel_error_ned_mps, sc.init.att_error_deg[2] * DEG, r_ins)


def _write_esg(w: LogWriter, t_ns: NDArray, part: dict, m: NDArray) -> None:
    """``/ins/esg`` (readouts) and ``/truth/esg`` (true spin axes and drift) for the outputs ``m`` of a block."""
    t_s = (np.asarray(t_ns, np.int64) / 1e9).tolist()
    for topic, schema_name, fields in (("/ins/esg", "ins_fg.EsgReadout", part["readouts"]),
                                       ("/truth/esg", "ins_fg.EsgTruth", part["truth"])):
        cols = {k_: np.asarray(v_)[m].tolist() for k_, v_ in fields.items()}
        w.write_json(topic, schema_name, t_ns, [{"t_s": t_s[i], **{k_: c_[i] for k_, c_ in cols.items()}}
                                                for i in range(len(t_s))])


def reset_records(t_ns: NDArray, accepted: NDArray, delta: NDArray, kind: str) -> tuple[NDArray, list[dict]]:
    """``/ins/reset`` records (docs/log_format.md) of the resets the INS tried in one block.

    Parameters
    ----------
    t_ns : (r,) int64 reset times (the end of the IMU sample after which each reset acts, the last
        one ending at or before its fix), ns since the voyage start.
    accepted : (r,) bool, applied (inside the gate) or refused.
    delta : (r, 9) from the kernels: computed ECEF position before the reset (m), position
        correction and velocity correction (after minus before), ECEF, m and m/s.
    kind : {"position", "full"}

    Returns
    -------
    t_ns, records : the times and one dict per reset: ``t_s``, ``kind``, ``accepted``,
        ``dpos_ned_m`` [3] (north and east: the position change in NED at the INS position before
        the reset; down: minus the height change, so the Earth's curvature does not show as a
        vertical correction) and ``dvel_ned_mps`` [3] (the ECEF velocity change in NED at the INS
        position after it); zeros for a refused reset.
    """
    t_ns = np.asarray(t_ns, np.int64)
    if len(t_ns) == 0:
        return t_ns, []
    r0 = delta[:, 0:3]
    ok = np.asarray(accepted, bool)
    r0 = np.where(ok[:, None], r0, frames.ecef_from_lla(0.0, 0.0, 0.0))  # refused: any frame (zeros below)
    lat0, lon0, h0 = frames.lla_from_ecef(r0)
    lat1, lon1, h1 = frames.lla_from_ecef(r0 + delta[:, 3:6])
    dp = np.einsum("nji,nj->ni", frames.C_en(lat0, lon0), delta[:, 3:6])
    dp[:, 2] = -(h1 - h0)  # the height change, not the chord's drop below the tangent plane
    dv = np.einsum("nji,nj->ni", frames.C_en(lat1, lon1), delta[:, 6:9])
    dp[~ok] = 0.0
    dv[~ok] = 0.0
    recs = [{"t_s": int(t) / 1e9, "kind": kind, "accepted": bool(a), "dpos_ned_m": p.tolist(), "dvel_ned_mps": v.tolist()}
            for t, a, p, v in zip(t_ns, ok, dp, dv)]
    return t_ns, recs


def _fix_velocity_refs(traj: Trajectory, fixes: aiding.Fixes, sigma_mps: float, rng: np.random.Generator) -> NDArray:
    """Velocity references (ECEF, m/s) of full resets: the true velocity plus N(0, sigma) north and east."""
    n = len(fixes.t_ns)
    if n == 0:
        return np.zeros((0, 3))
    st = traj.evaluate(fixes.t_ns / 1e9)
    lat, lon, _ = frames.lla_from_ecef(st.r_e_m)
    noise = np.zeros((n, 3))
    noise[:, :2] = sigma_mps * rng.standard_normal((n, 2))
    return st.v_e_mps + np.einsum("nij,nj->ni", frames.C_en(lat, lon), noise)


def _cat(parts: list[NavOutput]) -> NavOutput:
    return NavOutput(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("t_ns", "r_e_m", "v_e_mps", "C_eb")))


def _write_table(w: LogWriter, table: TableEncoders, t_hi: int) -> None:
    """The table's encoder readings (``/imu/table``) and true angles (``/truth/table``) up to ``t_hi``."""
    t_ns, true_rad, read_rad = table.take(t_hi)
    if len(t_ns):
        w.write_table("/imu/table", t_ns, table.mode, read_rad / DEG)
        w.write_table("/truth/table", t_ns, table.mode, true_rad / DEG)


def _write_block(w: LogWriter, sc: Scenario, first: bool, t_lo: int, t_hi: int, fixes: aiding.Fixes,
                 logm, head, depth) -> None:
    """Aiding messages whose times fall in ``(t_lo, t_hi]`` (``[0, t_hi]`` for the first block).

    Every aiding time array is sorted, so the block is a slice (found by bisection: the cost
    does not grow with the voyage's length)."""
    def sel(t):
        return slice(0 if first else int(np.searchsorted(t, t_lo, side="right")),
                     int(np.searchsorted(t, t_hi, side="right")))

    m = sel(fixes.t_ns)
    if m.stop > m.start:
        w.write_fixes("/fix", fixes.t_ns[m], fixes.lat_rad[m] / DEG, fixes.lon_rad[m] / DEG, fixes.height_m[m],
                      fixes.cov_enu_m2()[m], fixes.kind)
        w.write_json("/truth/fix", "ins_fg.FixTruth", fixes.t_ns[m],
                     [{"t_s": t / 1e9, "outlier": bool(o), "error_ned_m": e.tolist()}
                      for t, o, e in zip(fixes.t_ns[m], fixes.outlier[m], fixes.error_ned_m[m])])
    if logm is not None:
        m = sel(logm["t_ns"])
        w.write_json("/log", "ins_fg.LogSpeed", logm["t_ns"][m],
                     [{"t_s": t / 1e9, "kind": sc.log.kind, "vel_fwd_mps": float(a),
                       "vel_stbd_mps": None if np.isnan(b) else float(b), "sigma_mps": float(s)}
                      for t, a, b, s in zip(logm["t_ns"][m], logm["vel_fwd_mps"][m], logm["vel_stbd_mps"][m], logm["sigma_mps"][m])])
    if head is not None:
        m = sel(head["t_ns"])
        w.write_json("/heading", "ins_fg.Heading", head["t_ns"][m],
                     [{"t_s": t / 1e9, "kind": sc.heading.kind, "heading_deg": float(a), "sigma_deg": float(s)}
                      for t, a, s in zip(head["t_ns"][m], head["heading_deg"][m], head["sigma_deg"][m])])
    if depth is not None:
        m = sel(depth["t_ns"])
        w.write_json("/depth", "ins_fg.Depth", depth["t_ns"][m],
                     [{"t_s": t / 1e9, "depth_m": float(a), "sigma_m": float(s)}
                      for t, a, s in zip(depth["t_ns"][m], depth["depth_m"][m], depth["sigma_m"][m])])
