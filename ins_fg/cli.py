"""Command-line interface: ``ins-fg simulate``, ``smooth``, ``predict``, ``evaluate``, ``allan``, ``import-csv``, ``import-nmea``,
``export``, ``study`` and ``report``.

Every error that comes from bad input (a scenario key, a corrupt log, a missing file) is printed
as one line on stderr and exits with code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys

from . import __version__
from .errors import InsFgError

SIM_HELP = """Simulate a voyage and write its log (truth, INS output, raw IMU increments, fixes,
log speed, heading) to an MCAP file. SCENARIO is a TOML file or a built-in name
(see datasets/scenarios/). Options override the file."""


SMOOTH_HELP = """Smooth a voyage log into the best trajectory, its marginal uncertainty and the sensor
errors (GTSAM factor graph). A log with raw strapdown /imu increments: fixes, log speed, heading and
height with Earth-rate preintegration in ECEF (docs/smoother.md). A log with only the INS's own
output (/ins/nav: semi-analytic, geometric, analytic INS, or a strapdown INS without /imu): the INS's
error state and drifts, its resets, fixes, log and heading (docs/ins_output_smoothing.md). Bad
fixes are rejected by a robust kernel and listed in the summary."""


ALLAN_HELP = """IMU noise from a static recording: the overlapping Allan deviation of every gyro and
accelerometer axis of the log's raw /imu increments, and a non-negative weighted fit of angle random
walk, bias instability and rate random walk (gyros) and velocity random walk, bias instability and
rate random walk (accelerometers), IEEE 952. Prints a [smoother] TOML snippet for
`ins-fg smooth --config` on stdout; warnings (an IMU that is not static, a recording too short for
--max-tau) go to stderr and into the JSON. See docs/allan.md."""

IMPORT_CSV_HELP = """Import IMU, GNSS and INS tables (CSV or whitespace-separated) into a voyage log: /imu
increments in body axes (forward, right, down), /fix LocationFix with its ENU covariance, /ins/nav.
The column map names the columns, units, sensor axes, the time column and its epoch, and the origin
of local XYZ positions (docs/csv_import.md). Built-in maps: datasets/maps/ (kitti)."""

IMPORT_NMEA_HELP = """Import NMEA 0183 logs (one sentence a line, optionally prefixed by a receive time)
into a voyage log: /ins/nav from the INS, /fix from the GNSS (sigma from GST or HDOP), /heading
from the gyrocompass, /log from the speed log or ADCP, /sounder from the echo sounder, /depth from
a depth gauge. A device map (TOML) says which file or talker is which device; the defaults are in
docs/nmea.md. Bad lines are skipped and counted by reason; exit code 2 if nothing usable was found."""

EXPORT_HELP = """Export the navigation topics (/ins/nav, /solution/nav, /truth/nav, ...) and the fixes of a
voyage log and a solution file to CSV, GeoJSON or GPX 1.1, one row or point per record with its
1-sigma where there is one, times in ISO-8601 UTC (docs/export.md)."""


STUDY_HELP = """Accuracy study of an INS on a scenario, as Monte Carlo runs in parallel (local processes, or
a Dask cluster with --scheduler). KIND: reset-interval (free, reset-at-fix and smoothed error vs fix
interval), error-budget (each error source alone and the RSS: covariance analysis with the linear
error model beside Monte Carlo of the linear model and of the simulator), compare-types (the INS
types with the same sensors on the same voyage), rotation-modulation (strapdown with none,
single-axis and dual-axis rotation). Writes DIR/study.json, a CSV per table, PNG plots and an
offline index.html; finished runs are kept in DIR/runs/, so a study run again into the same DIR
resumes (docs/study.md)."""

PREDICT_HELP = """Free-running ESG monitor: apply the drift calibration of `ins-fg smooth --summary` on an
ESG log forward on a leg without fixes. On the calibrated voyage itself the prediction starts at the
calibration's end, from its last error state jointly with the coefficients; on another log of the
same INS it starts at the log's start from the alignment prior. Writes /solution/nav (the INS output
minus the predicted error, with sigma) and, with --summary, the summary (docs/esg.md section 6)."""

REPORT_HELP = """Report of one voyage: the track with the fixes (rejected fixes marked), north, east and
down error against time with +-sigma bands and the Schuler, Foucault and 24 h periods marked, heading
error, the estimated sensor errors against their truth, and the fit status, as PNGs and an offline
index.html (docs/report.md)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ins-fg", description="Marine inertial navigation: simulate INS voyages and evaluate them.")
    p.add_argument("--version", action="version", version=f"ins-fg {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("simulate", help="simulate a voyage into an MCAP log", description=SIM_HELP)
    s.add_argument("scenario", metavar="SCENARIO", help="scenario TOML path or built-in name (e.g. default)")
    s.add_argument("-o", "--output", required=True, metavar="voyage.mcap", help="output MCAP log (written atomically)")
    s.add_argument("--ins", choices=["strapdown", "semi_analytic", "geometric", "analytic", "esg"],
                   help="INS type (overrides ins.type)")
    s.add_argument("--hours", type=float, metavar="H", help="voyage length in hours (overrides voyage.duration_h)")
    s.add_argument("--seed", type=int, metavar="N", help="random seed; the same seed gives the same voyage bit for bit")
    s.add_argument("--fix-interval", metavar="DUR", help="time between position fixes, e.g. 30min, 1h, 6h (bare number: hours)")
    s.add_argument("--reset-at-fixes", action="store_true", help="reset the INS position at every accepted fix")
    s.add_argument("--rate", type=float, metavar="HZ", help="IMU sample rate in Hz (overrides ins.rate_hz)")
    s.add_argument("--summary", metavar="summary.json", help="write a JSON run summary")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")

    m = sub.add_parser("smooth", help="smooth a voyage log (raw IMU or INS output) with a GTSAM factor graph",
                       description=SMOOTH_HELP)
    m.add_argument("log", metavar="voyage.mcap", help="voyage log with raw /imu increments or /ins/nav output (and /fix, "
                   "/log, /heading, /depth, /ins/reset)")
    m.add_argument("-o", "--output", required=True, metavar="solution.mcap",
                   help="output MCAP: /solution/nav, /solution/imu_errors, /solution/fix, and for INS output /solution/ins_errors (written atomically)")
    m.add_argument("--summary", metavar="summary.json", help="write the run summary as JSON (atomically)")
    m.add_argument("--method", choices=["batch", "fixed-lag"], help="whole voyage at once, or a sliding window")
    m.add_argument("--node-interval", metavar="DUR", help="time between graph nodes, e.g. 10s (bare number: seconds)")
    m.add_argument("--fixes-every", metavar="DUR", help="thin the fixes to one per DUR, e.g. 6h (bare number: hours)")
    m.add_argument("--config", metavar="smooth.toml", help="smoother settings ([smoother] section; see docs/smoother.md)")
    m.add_argument("--robust", choices=["cauchy", "huber", "none"], help="robust kernel on fixes, log and heading")
    m.add_argument("--ins", metavar="TYPE", choices=["semi_analytic", "geometric", "analytic", "strapdown", "esg"],
                   help="the INS type of a log without raw /imu (semi_analytic, geometric, analytic, strapdown, esg); "
                   "a simulated log says it itself (docs/ins_output_smoothing.md)")
    m.add_argument("--problem", choices=["auto", "raw-imu", "ins-output"],
                   help="raw IMU increments or the INS's own output (default: by what the log holds)")
    m.add_argument("--imu-grade", metavar="NAME", help="take the IMU noise and bias priors from this sensor grade "
                   "(nav_rlg, tactical, ...; default: the log's own scenario, else nav_rlg)")
    m.add_argument("--dock", metavar="DUR", help="the ship lies at the dock for the first DUR: zero velocity (bare number: seconds)")
    m.add_argument("--window", metavar="DUR", help="fixed-lag window length (default 6h; bare number: hours)")
    m.add_argument("--lag", metavar="DUR", help="fixed-lag output lag (default 1h; bare number: hours)")
    m.add_argument("--checkpoint", metavar="DIR", help="fixed lag: store each window's result in DIR and resume from "
                   "it if the run stops (the log and settings must be the same)")
    m.add_argument("-q", "--quiet", action="store_true", help="no progress line (shown only when stderr is a terminal)")

    pr = sub.add_parser("predict", help="apply an ESG drift calibration forward on a leg without fixes",
                        description=PREDICT_HELP)
    pr.add_argument("log", metavar="LOG.mcap", help="ESG INS log (/ins/nav and /ins/esg; its fixes are not used)")
    pr.add_argument("--calibration", required=True, metavar="summary.json",
                    help="the summary of `ins-fg smooth` on an ESG log (its \"calibration\" entry)")
    pr.add_argument("-o", "--output", required=True, metavar="predicted.mcap",
                    help="output MCAP: /solution/nav (the corrected INS output), /solution/imu_errors, /solution/fix")
    pr.add_argument("--summary", metavar="summary.json", help="write the prediction's summary as JSON (atomically)")

    e = sub.add_parser("evaluate", help="errors of /ins/nav and /solution/nav against /truth/nav",
                       description="Report horizontal RMS, p95, max and final position error (m), the error rate "
                                   "(nmi/h and nmi per 24 h) and heading error of every solution topic in the "
                                   "logs, against the /truth/nav of the first: ins-fg evaluate voyage.mcap solution.mcap")
    e.add_argument("log", metavar="LOG.mcap", nargs="+", help="voyage log with /truth/nav, then any solution files")
    e.add_argument("--json", metavar="metrics.json", help="also write the metrics as JSON (atomically)")

    n = sub.add_parser("allan", help="IMU noise terms from a static recording (Allan deviation)", description=ALLAN_HELP)
    n.add_argument("log", metavar="LOG.mcap", help="voyage log with raw /imu increments, recorded static")
    n.add_argument("--json", metavar="allan.json", help="write every number (curve, per-axis fits, warnings) as JSON (atomically)")
    n.add_argument("--plot", metavar="allan.png", help="write the Allan deviation plot with the fitted terms (PNG, atomically)")
    n.add_argument("--max-tau", metavar="DUR", help="longest averaging time, e.g. 600s, 1h (bare number: seconds; "
                                                     "default a tenth of the recording)")
    n.add_argument("-o", "--output", metavar="smooth.toml", help="also write the [smoother] snippet to this file (atomically)")
    c = sub.add_parser("import-csv", help="import IMU, GNSS and INS tables (CSV or whitespace) into an MCAP log",
                       description=IMPORT_CSV_HELP)
    c.add_argument("files", metavar="FILE", nargs="+", help="input tables; each matches one table of the map by file name")
    c.add_argument("--map", required=True, metavar="map.toml",
                   help="column map (TOML path or built-in name, e.g. kitti; see docs/csv_import.md)")
    c.add_argument("-o", "--output", required=True, metavar="voyage.mcap", help="output MCAP log (written atomically)")

    q = sub.add_parser("import-nmea", help="import NMEA 0183 logs into an MCAP voyage log", description=IMPORT_NMEA_HELP)
    q.add_argument("files", metavar="FILE", nargs="+", help="NMEA log files")
    q.add_argument("-o", "--output", required=True, metavar="voyage.mcap", help="output MCAP log (written atomically)")
    q.add_argument("--devices", metavar="devices.toml", help="device map: which file (glob) or talker is which device")
    q.add_argument("--summary", metavar="summary.json", help="also write the import summary as JSON (atomically)")
    q.add_argument("--date", metavar="YYYY-MM-DD", help="UTC date of the first line, for files with no ZDA/RMC and no receive time")
    q.add_argument("--time-source", choices=["device", "receive"], default="device",
                   help="time from the sentence's own UTC field where it has one (device, default) or from the receive prefix")

    x = sub.add_parser("export", help="export navigation topics and fixes to CSV, GeoJSON or GPX",
                       description=EXPORT_HELP)
    x.add_argument("logs", metavar="LOG.mcap", nargs="+", help="voyage log, then optionally a solution file")
    x.add_argument("--format", choices=["csv", "geojson", "gpx"],
                   help="output format (default: from the extension of -o: .csv, .geojson/.json, .gpx)")
    x.add_argument("-o", "--output", required=True, metavar="FILE", help="output file (written atomically)")
    x.add_argument("--topics", metavar="T1,T2", help="only these topics (comma-separated), e.g. /solution/nav,/fix")

    y = sub.add_parser("study", help="accuracy studies: Monte Carlo, covariance analysis, plots", description=STUDY_HELP)
    y.add_argument("kind", metavar="KIND", choices=["reset-interval", "error-budget", "compare-types", "rotation-modulation"],
                   help="reset-interval, error-budget, compare-types or rotation-modulation")
    y.add_argument("scenario", metavar="SCENARIO", help="scenario TOML path or built-in name")
    y.add_argument("-o", "--output", required=True, metavar="DIR", help="study directory (created; resumed if it holds runs)")
    y.add_argument("--runs", type=int, default=5, metavar="N", help="Monte Carlo runs per case (default 5)")
    y.add_argument("--workers", type=int, default=1, metavar="N", help="local worker processes (default 1: in this process)")
    y.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on a Dask distributed cluster instead")
    y.add_argument("--seed", type=int, default=0, metavar="N", help="study seed (default 0)")
    y.add_argument("--intervals", metavar="1h,2h,4h", help="fix intervals of reset-interval (bare numbers: hours)")
    y.add_argument("--hours", type=float, metavar="H", help="voyage length, h (overrides voyage.duration_h)")
    y.add_argument("--rate", type=float, metavar="HZ", help="IMU rate, Hz (overrides ins.rate_hz)")
    y.add_argument("--ins", metavar="TYPE", help="INS type (overrides ins.type)")
    y.add_argument("--gyro", metavar="PRESET", help="gyro preset (replaces the [gyro] section)")
    y.add_argument("--accel", metavar="PRESET", help="accelerometer preset (replaces the [accel] section)")
    y.add_argument("--types", metavar="T1,T2", help="INS types of compare-types (default: all five)")
    y.add_argument("--linear-runs", type=int, default=200, metavar="N",
                   help="linear-model Monte Carlo runs per source, error-budget (default 200)")
    y.add_argument("--node-interval", metavar="DUR",
                   help="smoother node interval, raw-IMU and INS-output problems (default 60s; must divide 60 s)")
    y.add_argument("--limit-nmi", type=float, default=1.0, metavar="NMI",
                   help="reset-interval answer: the longest fix interval whose p95 error stays under NMI (default 1)")
    y.add_argument("-q", "--quiet", action="store_true", help="no progress bar")

    r = sub.add_parser("report", help="PNG plots and an offline HTML report of one voyage", description=REPORT_HELP)
    r.add_argument("logs", metavar="LOG.mcap", nargs="+", help="voyage log (with /truth/nav), then any solution files")
    r.add_argument("-o", "--output", required=True, metavar="DIR", help="report directory")
    return p


def _study(a: argparse.Namespace) -> int:
    from .scenario import parse_duration_s
    from .study import StudyOptions, run_study
    from .study.plots import close_all

    opts = StudyOptions(runs=a.runs, workers=a.workers, scheduler=a.scheduler, seed=a.seed, hours=a.hours,
                        rate_hz=a.rate, ins=a.ins, gyro=a.gyro, accel=a.accel, linear_runs=a.linear_runs,
                        limit_nmi=a.limit_nmi,
                        progress=not a.quiet and sys.stderr.isatty())
    if a.intervals:
        opts.intervals_h = [parse_duration_s(x.strip()) / 3600.0 for x in a.intervals.split(",") if x.strip()]
    if a.types:
        opts.types = [x.strip() for x in a.types.split(",") if x.strip()]
    if a.node_interval:
        opts.smoother = {**opts.smoother, "node_interval_s": _dur(a.node_interval, "s", "--node-interval")}
    res = run_study(a.kind, a.scenario, a.output, opts)
    close_all()
    ex = res.execution
    print(f"wrote {res.index_html}: {a.kind}, {ex.executed} run(s) executed, {ex.reused} reused, "
          f"{len(ex.failed)} failed, {ex.wall_s:.1f} s ({ex.backend})")
    for n in res.notes:
        print(f"note: {n}", file=sys.stderr)
    if ex.failed:
        print(f"ins-fg study: error: {len(ex.failed)} run(s) failed (listed in study.json; run again to retry them)",
              file=sys.stderr)
        return 1
    return 0


def _report(a: argparse.Namespace) -> int:
    from .report import write_report

    r = write_report(a.logs[0], a.logs[1:], a.output)
    print(f"wrote {r['index_html']}")
    for w in r["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _simulate(a: argparse.Namespace) -> int:
    from .io.atomic import write_text_atomic
    from .scenario import load, parse_duration_s, with_overrides
    from .simulate import simulate

    # the INS type is set before validation: the file's sensors may be those of that type only
    sc = load(a.scenario, overrides={"ins.type": a.ins} if a.ins else None)
    over = {}
    if a.hours is not None:
        over["voyage.duration_h"] = a.hours
    if a.fix_interval:
        over["fixes.interval_h"] = parse_duration_s(a.fix_interval) / 3600.0
    if a.reset_at_fixes:
        over["reset.at_fixes"] = True
    if a.rate is not None:
        over["ins.rate_hz"] = a.rate
    if a.seed is not None:
        over["scenario.seed"] = a.seed
    if over:
        sc = with_overrides(sc, **over)
    res = simulate(sc, a.output, progress=not a.quiet and sys.stderr.isatty())
    s = res.summary
    print(f"wrote {a.output}: {s['duration_h']:g} h of {s['ins_type']} INS at {s['imu_rate_hz']:g} Hz, "
          f"{s['fixes']} fixes ({s['fix_outliers']} outliers), {s['wall_s']:.1f} s")
    if a.summary:
        write_text_atomic(a.summary, json.dumps(s, indent=2, default=str))
    return 0


def _smooth(a: argparse.Namespace) -> int:
    from dataclasses import replace

    from .io.atomic import write_text_atomic
    from .smoother import SmootherConfig, smooth
    from .solution_io import summary_json

    cfg = SmootherConfig.load(a.config) if a.config else SmootherConfig()
    over = {}
    if a.method:
        over["method"] = a.method
    if a.node_interval:
        over["node_interval_s"] = _dur(a.node_interval, "s", "--node-interval")
        over["ins_output"] = {**cfg.ins_output, "node_interval_s": over["node_interval_s"]}
    if a.ins:
        over["ins_type"] = a.ins
    if a.problem:
        over["problem"] = a.problem.replace("-", "_")
    if a.fixes_every:
        over["fixes_every_s"] = _dur(a.fixes_every, "h", "--fixes-every")
    if a.robust:
        over["robust"] = a.robust
    if a.imu_grade:
        over["imu_grade"] = a.imu_grade
    if a.dock:
        over["dock_s"] = _dur(a.dock, "s", "--dock")
    if a.window:
        over["window_s"] = _dur(a.window, "h", "--window")
    if a.lag:
        over["lag_s"] = _dur(a.lag, "h", "--lag")
    if a.checkpoint:
        over["checkpoint_dir"] = a.checkpoint
    if over:
        cfg = replace(cfg, **over)
    progress = None
    if not a.quiet and sys.stderr.isatty():
        from .progress import TtyProgress

        progress = TtyProgress()
    sol = smooth(a.log, cfg, progress=progress)
    sol.to_mcap(a.output)
    s = sol.summary
    meas = ", ".join(f"{t} {m['used']} used/{m['rejected']} rejected" for t, m in s["measurements"].items() if t != "/imu")
    fit = s.get("fit", {})
    print(f"wrote {a.output}: {s['nodes']} nodes ({s['method']}), {s['iterations']} iterations, "
          f"{'converged' if s['converged'] else 'NOT converged'}, {s['runtime_s']:.1f} s; {meas}; fit "
          f"{'ok' if fit['ok'] else 'POOR'} ({fit['status']}, chi2/dof {fit.get('cost_per_dof', float('nan')):.2f})")
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if a.summary:
        write_text_atomic(a.summary, summary_json(s))
    return 0


def _predict(a: argparse.Namespace) -> int:
    from .io.atomic import write_text_atomic
    from .smoothing.esg import predict
    from .solution_io import summary_json

    sol = predict(a.log, a.calibration)
    sol.to_mcap(a.output)
    s = sol.summary
    pr = s["prediction"]
    print(f"wrote {a.output}: {s['nodes']} nodes from {pr['start_s'] / 3600:.2f} h "
          f"({'the calibration end' if pr['from_calibration_end'] else 'the log start'}), final position sigma "
          f"{math.hypot(*sol.pos_sigma_ned_m[-1, :2]):.0f} m, {s['runtime_s']:.1f} s; "
          f"{'converged' if s['converged'] else 'NOT converged'}, fit {s['fit']['status']}")
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if a.summary:
        write_text_atomic(a.summary, summary_json(s))
    return 0


def _dur(text: str, unit: str, opt: str) -> float:
    from .errors import ScenarioError
    from .scenario import parse_duration_s

    try:
        v = parse_duration_s(text, default_unit=unit)
    except ScenarioError as e:
        raise ScenarioError(f"{opt}: {e}") from None
    if not v > 0:
        raise ScenarioError(f"{opt} {text!r}: must be positive")
    return v


def _evaluate(a: argparse.Namespace) -> int:
    from .evaluate import evaluate_log, format_report
    from .io.atomic import write_text_atomic

    res = evaluate_log(*a.log)
    print(format_report(res))
    if a.json:
        write_text_atomic(a.json, json.dumps(res, indent=2))
    return 0


def _allan(a: argparse.Namespace) -> int:
    from .allan import allan_analysis
    from .io.atomic import write_text_atomic

    max_tau = _dur(a.max_tau, "s", "--max-tau") if a.max_tau else None
    res = allan_analysis(a.log, max_tau_s=max_tau)
    toml = res.to_toml()
    print(toml, end="")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if a.output:
        write_text_atomic(a.output, toml)
    if a.json:
        write_text_atomic(a.json, json.dumps(res.to_dict(), indent=2))
    if a.plot:
        res.plot(a.plot)
    return 0


def _import_csv(a: argparse.Namespace) -> int:
    from .io.csv_import import import_csv

    r = import_csv(a.files, a.map, a.output)
    parts = ", ".join(f"{n} on {t}" for t, n in r.counts.items())
    print(f"wrote {a.output}: {parts}; {r.duration_s:.1f} s from {r.start_utc}")
    for n in r.notes:
        print(f"note: {n}", file=sys.stderr)
    return 0


def _import_nmea(a: argparse.Namespace) -> int:
    import datetime as dt

    from .errors import NmeaError
    from .io.atomic import write_text_atomic
    from .io.nmea_import import format_summary, import_nmea

    date = None
    if a.date:
        try:
            date = dt.date.fromisoformat(a.date)
        except ValueError:
            raise NmeaError(f"--date {a.date!r}: expected YYYY-MM-DD") from None
    s = import_nmea(a.files, a.output, devices=a.devices, date=date, time_source=a.time_source)
    print(format_summary(s, a.output))
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if a.summary:
        write_text_atomic(a.summary, json.dumps(s, indent=2))
    return 0


def _export(a: argparse.Namespace) -> int:
    from .io.export import export

    topics = [t.strip() for t in a.topics.split(",") if t.strip()] if a.topics else None
    r = export(a.logs, a.output, fmt=a.format, topics=topics)
    parts = ", ".join(f"{n} from {t}" for t, n in r["counts"].items())
    print(f"wrote {a.output} ({r['format']}): {parts}")
    for w in r["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: raised where the program is, so that every output being
    written is discarded on the way out (the atomic writers remove their temporary files)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _on_signal(signum, frame) -> None:
    # a second signal must not cut the clean-up short
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ins-fg`` console script; returns the exit code.

    SIGINT (Ctrl-C) and SIGTERM end the command cleanly: the output file being written is not
    left behind, one line goes to stderr, and the exit code is 130 or 143 (128 + the signal).
    """
    a = _parser().parse_args(argv)
    old = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, _on_signal)
    except ValueError:  # not the main thread: leave signals to the caller
        pass
    try:
        code = _run(a)
    except KeyboardInterrupt as e:
        # the signals stay ignored: a second one while the process exits must not kill it mid-way
        signum = getattr(e, "signum", signal.SIGINT)
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        print(f"ins-fg {a.cmd}: interrupted by {signal.Signals(signum).name}; the output being written was "
              f"discarded", file=sys.stderr)
        return 128 + int(signum)
    except BaseException:
        _restore(old)
        raise
    _restore(old)
    return code


def _restore(old: dict) -> None:
    for s, h in old.items():
        if h is not None:
            signal.signal(s, h)


def _run(a: argparse.Namespace) -> int:
    try:
        if a.cmd == "simulate":
            return _simulate(a)
        if a.cmd == "evaluate":
            return _evaluate(a)
        if a.cmd == "smooth":
            return _smooth(a)
        if a.cmd == "allan":
            return _allan(a)
        if a.cmd == "predict":
            return _predict(a)
        if a.cmd == "import-csv":
            return _import_csv(a)
        if a.cmd == "import-nmea":
            return _import_nmea(a)
        if a.cmd == "export":
            return _export(a)
        if a.cmd == "study":
            return _study(a)
        if a.cmd == "report":
            return _report(a)
    except InsFgError as e:
        print(f"ins-fg {a.cmd}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"ins-fg {a.cmd}: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
