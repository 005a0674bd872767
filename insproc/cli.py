"""Command-line interface: parses options, calls the library, prints. No mathematics here."""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_at_start(signum, frame):
    # Ctrl-C while the modules below load: nothing has been written yet, so just leave
    sys.stderr.write("insproc: interrupted\n")
    os._exit(130)


try:
    _default_sigint = signal.signal(signal.SIGINT, _interrupted_at_start)
except ValueError:  # imported outside the main thread: signals are not ours to handle there
    _default_sigint = None

import math  # noqa: E402

import click  # noqa: E402
import numpy as np  # noqa: E402

from . import __version__  # noqa: E402
from .config import VEHICLE_PROFILES, check_option  # noqa: E402
from .errors import InsprocError  # noqa: E402
from .outage_drift import expand_outages  # noqa: E402

# the modules are loaded: from here on Ctrl-C is a KeyboardInterrupt that the commands turn
# into one line and exit status 130 after removing what they had started to write
if _default_sigint is not None:
    signal.signal(signal.SIGINT, _default_sigint)


class _Group(click.Group):
    """Turns InsprocError and usage errors into one line on stderr and exit status 2, never a
    traceback."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        import warnings

        # numpy's RuntimeWarnings (NaN in a reduction of damaged data) are not for the user:
        # the checks say what is wrong with the data in plain words
        warnings.filterwarnings("ignore", category=RuntimeWarning)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.ClickException as exc:
            message = " ".join(exc.format_message().split()).rstrip(".")
            hint = ""
            if isinstance(exc, click.UsageError) and exc.ctx is not None:
                hint = f"; see '{exc.ctx.command_path} --help'"
            click.echo(f"insproc: error: {message}{hint}", err=True)
            if not standalone_mode:
                raise
            sys.exit(2 if isinstance(exc, click.UsageError) else exc.exit_code)
        except click.Abort:
            click.echo("insproc: interrupted", err=True)
            if not standalone_mode:
                raise
            sys.exit(130)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx):
        from .writers.atomic import release_output_locks

        try:
            return super().invoke(ctx)
        except InsprocError as exc:
            click.echo(f"insproc: error: {exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("insproc: interrupted", err=True)
            sys.exit(130)
        finally:
            release_output_locks()


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="insproc")
def cli():
    """insproc: post-process inertial navigation logs (align, solve, diagnose)."""


def read_options(imu=None, imu_rotation=None, accel_unit=None, gyro_unit=None, **topics):
    """ReadOptions from the common reader options of the commands."""
    from .readers import ReadOptions

    rot = None
    if imu_rotation:
        try:
            rot = tuple(float(x) for x in imu_rotation.split(","))
            if len(rot) != 3 or not all(math.isfinite(x) for x in rot):
                raise ValueError
        except ValueError:
            raise InsprocError(
                f"--imu-rotation '{imu_rotation}': give roll,pitch,yaw in degrees, e.g. 0,0,90"
            ) from None
    return ReadOptions(imu=imu, imu_rotation_deg=rot, accel_unit=accel_unit,
                       gyro_unit=gyro_unit, **topics)


def reader_options(f):
    """Decorator adding the options that choose how a log is read."""
    for stream in ("odometry", "baro", "mag", "gnss", "imu"):
        f = click.option(f"--{stream}-topic", default=None, metavar="TOPIC",
                         help=f"MCAP/ULog topic of the {stream} stream (default: found by "
                              "message type)")(f)
    f = click.option("--gyro-unit", type=click.Choice(["deg/s", "rad/s"]), default=None,
                     help="unit the log's gyro really stores, when the reader got it wrong")(f)
    f = click.option("--accel-unit", type=click.Choice(["g", "mg", "m/s^2"]), default=None,
                     help="unit the log's accelerometer really stores, when the reader got "
                          "it wrong")(f)
    f = click.option("--imu-rotation", default=None, metavar="R,P,Y",
                     help="attitude of the IMU sensor frame in the body FRD frame, degrees "
                          "(roll,pitch,yaw), for rotated mountings")(f)
    f = click.option("--imu", type=int, default=None, metavar="N", callback=_checked,
                     help="which IMU instance to use (0-based); default: the best one")(f)
    return f


def _checked(ctx, param, value):
    """Click callback: the option's value checked against the schema in insproc.config."""
    return check_option(max(param.opts, key=len), value)


def _triple(text: str | None, option: str):
    if text is None:
        return None
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InsprocError(f"{option} '{text}': give three comma-separated numbers, e.g. 0,0,-0.2")
    return values


def _outages(values):
    out = []
    for text in values:
        try:
            spec = tuple(float(x) for x in text.split(","))
            if len(spec) not in (2, 3) or not all(math.isfinite(x) for x in spec):
                raise ValueError
        except ValueError:
            raise InsprocError(
                f"--gnss-outage '{text}': give START,DURATION or START,DURATION,EVERY in "
                "seconds, e.g. 120,60 or 120,60,180") from None
        if not spec[1] > 0 or (len(spec) == 3 and not spec[2] > spec[1]):
            raise InsprocError(f"--gnss-outage '{text}': DURATION must be positive and EVERY "
                               "longer than DURATION, e.g. 120,60,180")
        out.append(spec)
    return out


class _Progress:
    """A progress bar per stage on stderr, shown only on a terminal."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self._bar = None
        self._stage = None
        self._done = 0

    def __call__(self, stage: str, fraction: float):
        if not self.enabled:
            return
        if stage != self._stage:
            self.close()
            self._bar = click.progressbar(length=1000, label=f"{stage:>9}", file=sys.stderr)
            self._bar.__enter__()
            self._stage, self._done = stage, 0
        step = int(fraction * 1000) - self._done
        if step > 0:
            self._bar.update(step)
            self._done += step

    def close(self):
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
            self._bar = None


@cli.command()
@click.argument("log_path", metavar="LOG", type=click.Path(path_type=str))
@click.option("-o", "--output", "outdir", default=None, metavar="OUTDIR",
              help="output folder (default: LOG's name + '-insproc' in the current folder)")
@click.option("--force", is_flag=True, help="replace an existing output folder")
@click.option("--no-smooth", is_flag=True, help="forward filter only, no RTS smoother")
@click.option("--rate", type=float, default=None, metavar="HZ", callback=_checked,
              help="output rate in Hz (default 10, or the config file's)")
@click.option("--preset", default=None, help="IMU grade: consumer, industrial, tactical, navigation")
@click.option("--config", "config_path", default=None, metavar="TOML", help="configuration file")
@click.option("--lever-arm", default=None, metavar="X,Y,Z|auto",
              help="GNSS antenna position in the body frame (FRD), metres, or 'auto' to "
                   "estimate it in the filter (reported with whether the motion showed it); "
                   "default: the log's autopilot parameters, else 0,0,0")
@click.option("--nhc-lever-arm", default=None, metavar="X,Y,Z",
              help="where the non-holonomic constraint and the odometer apply (a car's rear "
                   "axle centre) from the IMU, body frame (FRD), metres")
@click.option("--gnss-latency", default=None, metavar="S|auto",
              help="how late the GNSS time stamps are, seconds (a fix stamped t describes "
                   "t - S), or 'auto' to estimate it from the log (one extra forward pass, "
                   "then refined as a filter state); default: the delay the log's onboard "
                   "estimator assumes, else 0")
@click.option("--heading-source", default="auto",
              type=click.Choice(["auto", "gnss-dual", "mag", "gyrocompass", "motion", "course"]))
@click.option("--initial-yaw", type=float, default=None, metavar="DEG", callback=_checked,
              help="initial heading, degrees clockwise from true north")
@click.option("--initial-yaw-sigma", type=float, default=None, metavar="DEG", callback=_checked,
              help="1-sigma of --initial-yaw in degrees (default 10)")
@click.option("--align", "align_path", default=None, metavar="FILE",
              help="use this alignment (JSON written by `insproc align -o`)")
@click.option("--window", default=None, metavar="START,END",
              help="align on this period at rest (seconds, the log's clock) instead of the "
                   "one found")
@click.option("--gnss-outage", multiple=True, metavar="START,DURATION[,EVERY]",
              help="drop GNSS over [START, START+DURATION) seconds (repeated every EVERY s "
                   "when given) and report the drift inside; repeatable")
@click.option("--mcap-flavor", type=click.Choice(["foxglove", "ros2"]), default="foxglove",
              help="solution.mcap message types: Foxglove JSON schemas or ROS 2 messages")
@click.option("-q", "--quiet", is_flag=True, help="no progress bars or summary")
@click.option("--vehicle", default=None,
              type=click.Choice(list(VEHICLE_PROFILES)),
              help="vehicle profile choosing the aiding defaults (non-holonomic constraints "
                   "for car/rover); default: the config file's, else generic")
@reader_options
def solve(log_path, outdir, force, no_smooth, rate, preset, config_path, lever_arm,
          nhc_lever_arm, gnss_latency, heading_source, initial_yaw, initial_yaw_sigma,
          align_path, window, gnss_outage, mcap_flavor, quiet, vehicle, **read_kw):
    """Align, run the forward EKF and the RTS smoother on LOG; write solution files."""
    import json
    import math
    import time
    from pathlib import Path

    from .config import load_config
    from .pipeline import SolveOptions
    from .pipeline import solve as run_solve
    from .readers import read_log
    from .writers.atomic import prepare_output_dir
    from .writers.run import write_run

    wall0 = time.perf_counter()
    config = load_config(config_path, preset, vehicle)
    if rate is not None:
        config.filter.output_rate_hz = rate
    if no_smooth:
        config.filter.smooth = False
    if lever_arm == "auto":
        config.gnss.lever_arm_state = True
    else:
        arm = _triple(lever_arm, "--lever-arm")
        if arm is not None:
            config.gnss.lever_arm_m = np.asarray(arm)
            config.gnss.lever_arm_from_log = False
    nhc_arm = _triple(nhc_lever_arm, "--nhc-lever-arm")
    if nhc_arm is not None:
        config.aiding.nhc_lever_arm_m = np.asarray(nhc_arm)
    if gnss_latency == "auto":
        config.gnss.estimate_latency = True
        config.gnss.latency_state = True
    elif gnss_latency is not None:
        try:
            latency = float(gnss_latency)
        except ValueError:
            raise InsprocError(f"--gnss-latency '{gnss_latency}': give seconds (e.g. 0.2) "
                               "or 'auto'") from None
        config.gnss.latency_s = check_option("--gnss-latency", latency)
        config.gnss.latency_from_log = False
    outdir = Path(outdir) if outdir else Path(Path(log_path).stem + "-insproc")
    # refuse before a long run, not after it; never replace an input; one run at a time
    prepare_output_dir(outdir, force, inputs=(log_path, config_path, align_path), lock=True)
    alignment = None
    if align_path is not None:
        from .estimation.align import Alignment
        from .readers.files import require_regular_file

        require_regular_file(align_path, "alignment file")
        try:
            with open(align_path) as fh:
                alignment = Alignment.from_json_dict(json.load(fh))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
            raise InsprocError(f"{align_path}: not a readable alignment file ({exc}); "
                               "write one with `insproc align LOG -o FILE`") from None
    outages = _outages(gnss_outage)  # bad numbers are refused before the log is read
    align_window = _parse_window(window) if window else None
    progress = _Progress(not quiet)
    log = read_log(log_path, read_options(**read_kw))
    options = SolveOptions(
        heading_source=heading_source,
        initial_yaw=None if initial_yaw is None else math.radians(initial_yaw),
        initial_yaw_sigma=None if initial_yaw_sigma is None else math.radians(initial_yaw_sigma),
        alignment=alignment, gnss_outages=outages, progress=progress, align_window=align_window,
        choose_imu=read_kw.get("imu") is None)
    try:
        result = run_solve(log, config, options)
    finally:
        progress.close()
    result.stats["total_wall_s"] = time.perf_counter() - wall0
    files = write_run(result, log, outdir, force=force, mcap_flavor=mcap_flavor,
                      config_dict=config.as_dict(), input_path=log_path)
    if not quiet:
        click.echo(format_solve_summary(result, outdir, files, time.perf_counter() - wall0))


def format_solve_summary(result, outdir, files, wall_s) -> str:
    """The few lines printed after a run."""
    import math

    from .outage_drift import format_outage_drift

    best = result.best
    st = result.stats
    lines = [f"processed {st['duration_s']:.1f} s of IMU data at {st['imu_rate_hz']:.0f} Hz "
             f"({st['imu_samples_processed']} samples, {st['epochs']} filter epochs)"]
    al = result.alignment
    if al:
        win = al.get("window_s")
        when = (f"on the rest period {win[0]:.2f}-{win[1]:.2f} s" if win
                else f"at t={al.get('time_s', float('nan')):.2f} s")
        lines.append(f"alignment {when}: heading from "
                     f"{al.get('heading_source', '?')}, yaw {al.get('yaw_deg', float('nan')):.1f}"
                     f" +/- {al.get('sigma_yaw_deg', float('nan')):.1f} deg")
    for name, u in st["updates"].items():
        lines.append(f"{name:>10}: {u['used']} used, {u['rejected']} rejected by the gate")
    if st.get("gnss_quality"):
        from .estimation.gnss_quality import summary_note

        note = summary_note(st["gnss_quality"])
        if note:
            lines.append(note)
    gs = st.get("gnss_states", {})
    rows = gs.get("lever_arm", []) + ([gs["latency"]] if "latency" in gs else [])
    for row in rows:
        lines.append(f"{row['name']:>16}: {row['value']:+.3f} +/- {row['sigma']:.3f} {row['unit']}"
                     f" (prior 1-sigma {row['prior_sigma']:.3f}): {row['verdict']}")
    if any(r["verdict"] != "observable" for r in rows):
        lines.append("                  (the motion did not show those: their values are "
                     "about the prior's; measure them and pass --lever-arm / --gnss-latency)")
    boosts = st.get("reacquisition_boosts") or []
    if boosts:
        spans = ", ".join(f"{b['start_s']:.1f}-{b['end_s']:.1f} s" for b in boosts)
        lines.append(f"re-ran the forward filter with raised INS process noise over {spans}: "
                     "GNSS had to be re-acquired after it, so the INS drifted more than its "
                     "model allowed there")
    lines += format_outage_drift(st.get("outage_drift", []))
    s_pos = best.pos_sigma_ned[-1]
    s_att = [math.degrees(x) for x in best.euler_sigma[-1]]
    lines.append(f"final 1-sigma ({best.label}): position N/E/D {s_pos[0]:.2f}/{s_pos[1]:.2f}/"
                 f"{s_pos[2]:.2f} m, roll/pitch/yaw {s_att[0]:.2f}/{s_att[1]:.2f}/{s_att[2]:.2f} deg")
    for w in result.warnings:
        lines.append(f"warning: {w}")
    lines.append(f"wrote {', '.join(p.name for p in files)} to {outdir}/ in {wall_s:.1f} s")
    return "\n".join(lines)




@cli.command()
@click.argument("log_path", metavar="LOG")
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON")
@reader_options
def info(log_path, as_json, **options):
    """Summarize LOG: streams, rates, gaps, units, GNSS fix quality, warnings."""
    import json

    from .inspect import format_summary, summarize
    from .readers import read_log

    summary = summarize(read_log(log_path, read_options(**options)))
    click.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))


# ---- insproc simulate -------------------------------------------------------------------------

@cli.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scenario", type=click.Choice(["stationary", "racetrack", "coning", "sideways"]),
              default="racetrack", show_default=True, help="trajectory to simulate")
@click.option("--duration", type=float, default=300.0, show_default=True, help="seconds",
              callback=_checked)
@click.option("--imu-rate", type=float, default=200.0, show_default=True, help="IMU rate, Hz",
              callback=_checked)
@click.option("--gnss-rate", type=float, default=10.0, show_default=True, callback=_checked,
              help="GNSS rate, Hz (0: no GNSS)")
@click.option("--preset", default="consumer", show_default=True,
              help="IMU error grade: consumer, industrial, tactical, navigation, or perfect")
@click.option("--seed", type=int, default=0, show_default=True, help="random seed")
@click.option("--gnss-outage", "outages", multiple=True, metavar="START,DURATION",
              help="GNSS outage window in seconds (repeatable)")
@click.option("--lever-arm", default="0,0,0", show_default=True, metavar="X,Y,Z",
              help="GNSS antenna position in body FRD, metres")
@click.option("--rates", is_flag=True, help="write IMU rates instead of increments")
@click.option("--truth-rate", type=float, default=None, callback=_checked,
              help="rate of truth.csv rows, Hz (default: the IMU rate)")
@click.option("--force", is_flag=True, help="replace OUTDIR if it exists")
def simulate(outdir, scenario, duration, imu_rate, gnss_rate, preset, seed, outages, lever_arm,
             rates, truth_rate, force):
    """Simulate a log with exact truth and write it as a CSV log folder OUTDIR."""
    import time

    from . import sim
    from .config import preset_imu
    from .writers.csv_log import folder_readme, write_csv_log

    wall = time.perf_counter()
    if duration <= 0 or imu_rate <= 0 or gnss_rate < 0:
        raise InsprocError("--duration and --imu-rate must be positive, --gnss-rate >= 0")
    imu_model = None if preset == "perfect" else preset_imu(preset)
    gnss = sim.GnssModel(lever_arm_m=tuple(_triple(lever_arm, "--lever-arm")),
                         outages=expand_outages(_outages(outages), 0.0, duration))
    stride = 1 if truth_rate is None else max(int(round(imu_rate / truth_rate)), 1)
    trajectory = sim.SCENARIOS[scenario](duration)
    log = sim.simulate(trajectory, imu_model, imu_rate_hz=imu_rate,
                       gnss_rate_hz=gnss_rate or None, seed=seed, increments=not rates,
                       gnss=gnss)
    t_sim = time.perf_counter() - wall
    command = (f"insproc simulate {outdir} --scenario {scenario} --duration {duration:g} "
               f"--imu-rate {imu_rate:g} --gnss-rate {gnss_rate:g} --preset {preset} "
               f"--seed {seed}" + "".join(f" --gnss-outage {o}" for o in outages)
               + (f" --lever-arm {lever_arm}" if any(_triple(lever_arm, "--lever-arm")) else "")
               + (" --rates" if rates else "")
               + (f" --truth-rate {truth_rate:g}" if truth_rate else ""))
    readme = folder_readme(log, command=command, truth_stride=stride)
    files = write_csv_log(log, outdir, force=force, readme=readme, truth_stride=stride)
    click.echo(f"simulated {scenario}: {duration:g} s, {len(log.imu)} IMU samples, "
               f"{0 if log.gnss is None else len(log.gnss)} GNSS fixes in {t_sim:.1f} s; "
               f"wrote {', '.join(p.name for p in files)} to {outdir} "
               f"({time.perf_counter() - wall:.1f} s total)")


@cli.command("diagnose")
@click.argument("run", type=click.Path(exists=True))
@click.option("--json", "as_json", is_flag=True, help="print the diagnosis as JSON")
@click.option("--html", "html_path", type=click.Path(dir_okay=False), default=None,
              metavar="FILE", help="also write an HTML report with plots to FILE")
def diagnose_cmd(run, as_json, html_path):
    """Can this trajectory be trusted? RUN is the output folder of 'insproc solve'."""
    import json as _json

    from .diagnostics import diagnose, format_diagnosis
    from .jsonable import to_json
    from .run_folder import load_run_checked

    if html_path:
        from .writers.atomic import prepare_output_file
        prepare_output_file(html_path)  # before the work, not after it
    result, reference, truth = load_run_checked(run)
    d = diagnose(result, reference, truth)
    if html_path:
        from .writers.report import write_report
        write_report(result, d, html_path, reference, truth, title=f"insproc diagnosis: {run}")
    if as_json:
        click.echo(_json.dumps(to_json(d), indent=1, allow_nan=False))
    else:
        click.echo(format_diagnosis(d))
        if html_path:
            click.echo(f"report: {html_path}")




def _parse_window(text):
    try:
        start, end = (float(x) for x in text.split(","))
        if not (math.isfinite(start) and math.isfinite(end) and end > start):
            raise ValueError
    except ValueError:
        raise InsprocError(f"--window '{text}': give START,END in seconds with END after "
                           "START, e.g. 5,25") from None
    return start, end


@cli.command("align")
@click.argument("log_path", metavar="LOG", type=click.Path())
@reader_options
@click.option("--json", "as_json", is_flag=True, help="print the result as JSON")
@click.option("-o", "output", type=click.Path(), default=None, metavar="FILE",
              help="write the JSON result to FILE (for solve --align FILE)")
@click.option("--preset", default=None, help="IMU preset: consumer, industrial, tactical, navigation")
@click.option("--config", "config_path", type=click.Path(), default=None, metavar="TOML",
              help="configuration file (IMU noise model and more)")
@click.option("--heading-source", default="auto", show_default=True,
              type=click.Choice(["auto", "gnss-dual", "mag", "gyrocompass", "motion", "course"]),
              help="where the heading comes from")
@click.option("--initial-yaw", type=float, default=None, metavar="DEG", callback=_checked,
              help="heading given by the user, degrees clockwise from true north")
@click.option("--initial-yaw-sigma", type=float, default=None, metavar="DEG", callback=_checked,
              help="1-sigma of --initial-yaw, degrees (default 10)")
@click.option("--window", default=None, metavar="START,END",
              help="align on this period (seconds on the log clock) instead of the detected one")
def align_command(log_path, as_json, output, preset, config_path, heading_source, initial_yaw,
                  initial_yaw_sigma, window, **read_kw):
    """Find the stationary periods, level, find the heading and the initial sensor errors."""
    import json
    import math

    from .config import load_config
    from .estimation.align import align, format_alignment
    from .readers import read_log
    from .writers.atomic import atomic_file, prepare_output_file

    win = _parse_window(window) if window else None
    if output:
        prepare_output_file(output)  # before the work, not after it
    cfg = load_config(config_path, preset)
    log = read_log(log_path, read_options(**read_kw))
    al = align(log, cfg.imu, heading_source=heading_source,
               initial_yaw=None if initial_yaw is None else math.radians(initial_yaw),
               initial_yaw_sigma=None if initial_yaw_sigma is None
               else math.radians(initial_yaw_sigma), window=win)
    text = json.dumps(al.to_json_dict(), indent=2)
    if output:
        with atomic_file(output) as tmp:
            tmp.write_text(text + "\n")
    click.echo(text if as_json else format_alignment(al))


def main():
    cli(prog_name="insproc")


if __name__ == "__main__":
    main()
