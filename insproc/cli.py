"""Command-line interface: parses options, calls the library, prints. No mathematics here."""

from __future__ import annotations

import os
import signal
import sys

# numpy marks each array of 4 MB or more for transparent huge pages (madvise). Where the kernel's
# THP "defrag" setting is "madvise" (its default), a page fault in such an array waits for
# synchronous memory compaction whenever no huge page is free (numpy issue 31590): on the 2-core
# machine of benchmarks/bench_solve.py a 1-hour solve spent 8-11 of its 24 CPU-s in the kernel
# that way, 1.6 with ordinary pages. The CLI is a process of its own, so it asks numpy for
# ordinary pages unless the user set NUMPY_MADVISE_HUGEPAGE; the library leaves numpy alone.
# (numpy reads the variable when it is first imported, which is below, in the commands.)
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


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

from . import __version__  # noqa: E402
from .errors import InsprocError  # noqa: E402

# numpy, scipy, numba and the estimator are imported inside the commands: `insproc --help`
# and option errors answer at once instead of after seconds of imports.

# the modules are loaded: from here on Ctrl-C is a KeyboardInterrupt that the commands turn
# into one line and exit status 130 after removing what they had started to write
if _default_sigint is not None:
    signal.signal(signal.SIGINT, _default_sigint)


def check_option(option: str, value):
    """:func:`insproc.config.check_option`, imported when an option is checked."""
    from .config import check_option as check

    return check(option, value)


class _VehicleChoice(click.Choice):
    """The vehicle profiles of :mod:`insproc.config`, looked up only when an option is parsed
    or its help shown (the config module pulls in numpy)."""

    def __init__(self):
        super().__init__(())

    @property
    def choices(self):
        from .config import VEHICLE_PROFILES

        return tuple(VEHICLE_PROFILES)

    @choices.setter
    def choices(self, value):
        pass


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


#: what each stage of `solve` is, for the line printed when it starts
_STAGES = {"latency": "latency pre-pass: forward filter to measure the GNSS delay",
           "forward": "forward filter (the smoother follows)"}


class _Progress:
    """A line on stderr when a stage (a filter pass) starts, and a progress bar per stage on
    a terminal; nothing when disabled (``--quiet``)."""

    def __init__(self, enabled: bool):
        self.quiet = not enabled
        self.enabled = enabled and sys.stderr.isatty()
        self._bar = None
        self._stage = None
        self._done = 0
        self._last = 0.0

    def say(self, text: str) -> None:
        if not self.quiet:
            self.close()
            click.echo(text, err=True)

    def __call__(self, stage: str, fraction: float):
        if self.quiet:
            return
        if stage != self._stage or fraction < self._last - 0.5:  # a new pass
            again = stage == self._stage
            what = _STAGES.get(stage, stage)
            if stage.startswith("IMU "):  # a trial pass of the IMU choice (no smoother)
                imu, _, inner = stage.partition(": ")
                what = f"trying {imu}: " + ("latency pre-pass" if inner == "latency"
                                            else "forward pass")
            self.say(what + (" again (raised process noise where "
                                                      "GNSS was re-acquired)" if again else ""))
            if self.enabled:
                self._bar = click.progressbar(length=1000, label=f"{stage:>9}", file=sys.stderr)
                self._bar.__enter__()
            self._stage, self._done = stage, 0
        self._last = fraction
        step = int(fraction * 1000) - self._done
        if step > 0 and self._bar is not None:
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
@click.option("--mounting", default=None, metavar="R,P,Y|auto|off",
              help="IMU mounting on the vehicle, roll,pitch,yaw degrees of the IMU frame in "
                   "the vehicle frame (applied after --imu-rotation), for NHC/odometry; "
                   "'auto' (default with those, and with ZUPT on a pedestrian) estimates "
                   "yaw and pitch (roll when it exceeds what the road explains) from a first "
                   "pass without them, 'off' takes the IMU axes as the vehicle's")
@click.option("--mag-calibration", type=click.Choice(["auto", "off"]), default=None,
              help="fit hard-iron offsets (and soft-iron scale) of a magnetometer whose "
                   "offsets the log does not say are applied; default auto")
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
@click.option("--export", "export", default=None, metavar="FORMATS",
              help="also write the track / tables as kml,gpx,geojson,parquet "
                   "(comma-separated)")
@click.option("-q", "--quiet", is_flag=True, help="no progress bars or summary")
@click.option("--vehicle", default=None,
              type=_VehicleChoice(),
              help="vehicle profile choosing the aiding defaults (non-holonomic constraints "
                   "for car/rover); default: the config file's, else generic")
@click.option("--tune", type=click.Choice(["on", "off"]), default="on", show_default=True,
              help="identify the IMU and GNSS noise model from the log (the preset and the "
                   "config file's values are the starting point; values set in the file stay "
                   "fixed), used when it predicts withheld GNSS better than the preset; off: "
                   "use them as they are")
@reader_options
def solve(log_path, outdir, force, no_smooth, rate, preset, config_path, lever_arm,
          nhc_lever_arm, mounting, mag_calibration, gnss_latency, heading_source, initial_yaw,
          initial_yaw_sigma, align_path, window, gnss_outage, mcap_flavor, export, quiet, vehicle,
          tune, **read_kw):
    """Align, run the forward EKF and the RTS smoother on LOG; write solution files."""
    import gc
    import json
    import math
    import time
    from pathlib import Path

    import numpy as np

    from .config import load_config
    from .preload import Preload
    from .startup import announce_compilation, cache_is_cold, ensure_kernels
    from .writers.atomic import prepare_output_dir

    # the estimator's and the writers' modules load on a second thread while this one reads
    # the log (see insproc.preload); they are some 150k objects that live as long as the
    # process: once they are loaded, the collector's full passes need not walk them (0.24 of
    # the 0.37 CPU-s it took in a 1-hour solve); handed back when the command ends, so that a
    # process running many solves (the tests, a notebook) still collects what was garbage at
    # the freeze (insproc batch calls this function outside a click context: no preload
    # thread and no freeze there)
    context = click.get_current_context(silent=True)
    preload = None
    if context is not None:
        context.call_on_close(gc.unfreeze)
        preload = Preload(warm_kernels=not cache_is_cold())
    from .writers.export import parse_formats

    wall0 = time.perf_counter()
    export = parse_formats(export)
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
    if mounting is not None:
        from .config import parse_mounting

        config.aiding.mounting = parse_mounting(mounting)
    if mag_calibration is not None:
        config.aiding.mag_calibration = mag_calibration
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
    alignment = align_imu = None
    if align_path is not None:
        from .estimation.align import Alignment
        from .readers.files import require_regular_file

        require_regular_file(align_path, "alignment file")
        try:
            with open(align_path) as fh:
                align_dict = json.load(fh)
            alignment = Alignment.from_json_dict(align_dict)
        except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
            raise InsprocError(f"{align_path}: not a readable alignment file ({exc}); "
                               "write one with `insproc align LOG -o FILE`") from None
        align_imu = align_dict.get("imu")
    outages = _outages(gnss_outage)  # bad numbers are refused before the log is read
    align_window = _parse_window(window) if window else None
    progress = _Progress(not quiet)
    say = progress.say
    cold = announce_compilation(say)  # before the reader compiles its part
    t_read, cpu_read = time.perf_counter(), time.process_time()
    from .readers import read_log

    log = read_log(log_path, read_options(**read_kw))
    t_read, cpu_read = time.perf_counter() - t_read, time.process_time() - cpu_read
    if preload is not None:
        preload.wait()
        gc.freeze()
    from .api import imu_named
    from .pipeline import SolveOptions, require_streams
    from .pipeline import solve as run_solve
    from .writers.run import hash_in_background, write_run

    require_streams(log)  # a log solve cannot use is one line, before the long compile
    input_sha256 = hash_in_background(log_path)  # for summary.json, while the filter runs
    if cold:
        ensure_kernels(say, announce=False)  # every reader's and the solve's kernels, at once
    if align_imu is not None and read_kw.get("imu") is None:
        log = imu_named(log, align_imu)  # the IMU the alignment was computed on
        say(f"using IMU {align_imu}, the one {align_path} was aligned on")
    _say_plan(say, log, read_kw.get("imu") is None and alignment is None, config)
    options = SolveOptions(
        heading_source=heading_source,
        initial_yaw=None if initial_yaw is None else math.radians(initial_yaw),
        initial_yaw_sigma=None if initial_yaw_sigma is None else math.radians(initial_yaw_sigma),
        alignment=alignment, gnss_outages=outages, progress=progress, align_window=align_window,
        choose_imu=read_kw.get("imu") is None, tune=tune == "on")
    try:
        result = run_solve(log, config, options)
    finally:
        progress.close()
    result.stats["total_wall_s"] = time.perf_counter() - wall0
    # the stages in the order they run; write_run adds "write" (the files before summary.json)
    result.stats["stage_wall_s"] = {"read": t_read, **result.stats.get("stage_wall_s", {})}
    result.stats["stage_cpu_s"] = {"read": cpu_read, **result.stats.get("stage_cpu_s", {})}
    files = write_run(result, log, outdir, force=force, mcap_flavor=mcap_flavor,
                      config_dict=config.as_dict(), input_path=log_path, export=export,
                      input_sha256=input_sha256)
    if not quiet:
        click.echo(format_solve_summary(result, outdir, files, time.perf_counter() - wall0))


def _say_plan(say, log, choosing: bool, config) -> None:
    """The first lines of `solve`: what was read and what the passes will be."""
    imus = [i for i in [log.imu, *log.other_imus] if i is not None]
    if log.imu is not None:
        say(f"read {len(log.imu)} IMU samples at {log.imu.rate_hz:.0f} Hz"
            + (f", {len(log.gnss)} GNSS fixes" if log.gnss is not None else ""))
    same_rate = [i for i in imus if log.imu and abs(i.rate_hz - log.imu.rate_hz)
                 < 0.1 * log.imu.rate_hz]
    if choosing and len(same_rate) > 1:
        say(f"{len(same_rate)} IMUs ({', '.join(i.name for i in same_rate)}): a forward pass "
            "with each, keeping the one that fits the GNSS best (--imu N chooses yourself)")
    if config.gnss.estimate_latency:
        say("GNSS latency: auto (a pre-pass measures it, then the filter refines it)")


def format_solve_summary(result, outdir, files, wall_s) -> str:
    """The few lines printed after a run."""
    import math

    from .outage_drift import format_outage_drift

    best = result.best
    st = result.stats
    lines = [f"processed {st['duration_s']:.1f} s of IMU data at {st['imu_rate_hz']:.0f} Hz "
             f"({st['imu_samples_processed']} samples, {st['epochs']} filter epochs)"]
    from .estimation.backward import format_coverage

    lines += format_coverage(st.get("coverage") or {})
    al = result.alignment
    if al:
        win = al.get("window_s")
        when = (f"on the rest period {win[0]:.2f}-{win[1]:.2f} s" if win
                else f"at t={al.get('time_s', float('nan')):.2f} s")
        lines.append(f"alignment {when}: heading from "
                     f"{al.get('heading_source', '?')}, yaw {al.get('yaw_deg', float('nan')):.1f}"
                     f" +/- {al.get('sigma_yaw_deg', float('nan')):.1f} deg"
                     + (f" (best of {len(al['candidates'])} candidates, listed in summary.json "
                        "and by `insproc align`)" if len(al.get("candidates") or []) > 1 else ""))
    for name, u in st["updates"].items():
        lines.append(f"{name:>10}: {u['used']} used, {u['rejected']} rejected by the gate")
    if st.get("gnss_quality"):
        from .estimation.gnss_quality import summary_note

        note = summary_note(st["gnss_quality"])
        if note:
            lines.append(note)
    from .estimation.mag_calibration import format_calibration
    from .estimation.observability import format_installation

    lines += format_installation(st.get("installation") or {})
    lines += format_calibration(st.get("mag_calibration") or {})
    boosts = st.get("reacquisition_boosts") or []
    if boosts:
        spans = ", ".join(f"{b['start_s']:.1f}-{b['end_s']:.1f} s" for b in boosts)
        lines.append(f"re-ran the forward filter with raised INS process noise over {spans}: "
                     "GNSS had to be re-acquired after it, so the INS drifted more than its "
                     "model allowed there")
    if st.get("noise_model"):
        from .estimation.tuning import format_report

        lines += format_report(st["noise_model"])
    from .estimation import gnss_error_model

    lines += gnss_error_model.format_report(st.get("gnss_error_model") or {})
    lines += gnss_error_model.format_rest_noise((st.get("aiding") or {}).get("rest_noise"))
    lines += format_outage_drift(st.get("outage_drift", []))
    stages = st.get("stage_wall_s") or {}
    if stages:
        lines.append("time per stage: " + ", ".join(
            f"{name.replace('_', ' ')} {sec:.1f} s" for name, sec in stages.items()
            if sec >= 0.05 or name in ("read", "write")))
    s_pos = best.pos_sigma_ned[-1]
    s_att = [math.degrees(x) for x in best.euler_sigma[-1]]
    lines.append(f"final 1-sigma ({best.label}): position N/E/D {s_pos[0]:.2f}/{s_pos[1]:.2f}/"
                 f"{s_pos[2]:.2f} m, roll/pitch/yaw {s_att[0]:.2f}/{s_att[1]:.2f}/{s_att[2]:.2f} deg")
    from .estimation.yaw_observability import format_yaw_report

    lines += format_yaw_report(st.get("yaw_observability") or {})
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

    log = read_log(log_path, read_options(**options))
    summary = summarize(log)
    click.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))
    if not as_json:
        start = log.metadata.get("start_utc") if log.utc_offset_s is not None else None
        click.echo(f"clock: {log.metadata.get('time_base', 'the log clock, seconds')}; "
                   + (f"UTC start {start} (from {log.utc_offset_source})" if start else
                      "no UTC in this log (outputs keep the log clock only)"))
    same_rate = [i for i in log.other_imus if log.imu is not None
                 and abs(i.rate_hz - log.imu.rate_hz) < 0.1 * log.imu.rate_hz]
    if not as_json and same_rate and options.get("imu") is None:
        click.echo(f"IMU choice: align and solve try each of the {len(same_rate) + 1} IMUs at "
                   f"{log.imu.rate_hz:.0f} Hz (a forward pass each) and keep the one that fits "
                   "the GNSS best; --imu N chooses one yourself")


# ---- insproc simulate -------------------------------------------------------------------------

@cli.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scenario", type=click.Choice([
    "stationary", "racetrack", "coning", "sideways", "moving-start", "end-rest", "idle-vibration",
    "slow-rover", "pedestrian", "copter-hover"]), default="racetrack", show_default=True,
    help="trajectory to simulate; the last six are start-up cases (moving from the first "
         "sample, 3 s rest then 60 s at the end, engine-idle vibration, 0.3 m/s rover, walker, "
         "copter with propeller vibration and no magnetometer)")
@click.option("--duration", type=float, default=None,
              help="seconds [default: 300, or the start-up case's own length]", callback=_checked)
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
    from .outage_drift import expand_outages
    from .writers.csv_log import folder_readme, write_csv_log

    wall = time.perf_counter()
    if duration is None:
        duration = sim.STARTUP_SCENARIOS.get(scenario, 300.0)
    if duration <= 0 or imu_rate <= 0 or gnss_rate < 0:
        raise InsprocError("--duration and --imu-rate must be positive, --gnss-rate >= 0")
    imu_model = None if preset == "perfect" else preset_imu(preset)
    gnss = sim.GnssModel(lever_arm_m=tuple(_triple(lever_arm, "--lever-arm")),
                         outages=expand_outages(_outages(outages), 0.0, duration))
    stride = 1 if truth_rate is None else max(int(round(imu_rate / truth_rate)), 1)
    trajectory = sim.SCENARIOS[scenario](duration)
    log = sim.simulate(trajectory, imu_model, imu_rate_hz=imu_rate,
                       gnss_rate_hz=gnss_rate or None, seed=seed, increments=not rates,
                       gnss=gnss, **sim.SCENARIO_OPTIONS.get(scenario, {}))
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
@click.option("--strict", is_flag=True,
              help="exit with status 1 when any check fails (to gate a CI job on it)")
def diagnose_cmd(run, as_json, html_path, strict):
    """Can this trajectory be trusted? RUN is the output folder of 'insproc solve'."""
    import json as _json

    from .api import diagnose_run
    from .diagnostics import format_diagnosis
    from .jsonable import to_json

    if html_path:
        from .extras import require
        from .writers.atomic import prepare_output_file

        require("matplotlib", "diagnose --html")
        prepare_output_file(html_path)  # before the work, not after it
    d, result, reference, truth = diagnose_run(run)
    if html_path:
        from .writers.report import write_report
        write_report(result, d, html_path, reference, truth,
                     title=f"insproc diagnosis: {d.get('log') or run}")
    if as_json:
        click.echo(_json.dumps(to_json(d), indent=1, allow_nan=False))
    else:
        click.echo(format_diagnosis(d))
        if html_path:
            click.echo(f"report: {html_path}")
    if strict and d["verdict"] == "fail":
        click.echo(f"insproc: diagnose --strict: {d['counts']['fail']} check(s) failed",
                   err=True)
        sys.exit(1)




@cli.command("batch")
@click.argument("inputs", nargs=-1, required=True, metavar="LOG_OR_FOLDER_OR_GLOB...")
@click.option("-o", "--output", "runs_dir", required=True, metavar="RUNS",
              help="folder of the run folders, fleet.parquet, fleet.csv and index.html")
@click.option("--jobs", type=int, default=None, metavar="N",
              help="logs solved at once on this machine (default: one per core)")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="send the logs to this Dask distributed scheduler (tcp://host:8786) "
                   "instead; its workers need insproc and the files on a shared filesystem")
@click.option("--timeout", type=float, default=None, metavar="S",
              help="kill and record a log not finished after S seconds")
@click.option("--memory-limit", default=None, metavar="SIZE",
              help="kill and record a log whose solver uses more memory than SIZE (e.g. 2GB)")
@click.option("--retries", type=int, default=1, show_default=True,
              help="attempts again at a log whose solver process died")
@click.option("--force", is_flag=True, help="solve again logs whose runs are up to date")
@click.option("-q", "--quiet", is_flag=True, help="no progress lines")
def batch_cmd(inputs, runs_dir, jobs, scheduler, timeout, memory_limit, retries, force, quiet,
              **solve_params):
    """Solve and diagnose every log found into RUNS/, one run folder each, plus a fleet table.

    Takes every option of `solve`. A rerun skips the logs whose runs are up to date (same
    input SHA-256, insproc version and options). Exit status 1 when a log failed.
    """
    from .batch import OK, run_batch
    from .extras import require

    require("matplotlib", "insproc batch (a report.html per log)", "batch")
    require("pyarrow", "insproc batch (fleet.parquet)", "batch")
    rows = run_batch(inputs, runs_dir, solve_params, jobs=jobs, scheduler=scheduler,
                     timeout_s=timeout, memory_limit=memory_limit, retries=retries, force=force,
                     quiet=quiet)
    failed = sum(r["status"] != OK for r in rows)
    if not quiet:
        click.echo(f"{len(rows) - failed} solved ({sum(bool(r['resumed']) for r in rows)} up to "
                   f"date), {failed} failed; wrote fleet.parquet, fleet.csv, index.html to "
                   f"{runs_dir}/")
    sys.exit(1 if failed else 0)


# batch takes every option of solve (those added to solve later too), except its own
batch_cmd.params += [p for p in solve.params
                     if p.name not in ("log_path", "outdir", "force", "quiet")]  # see batch.py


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

    from .api import align, alignment_json
    from .config import load_config
    from .estimation.align import format_alignment
    from .fileio import atomic_file
    from .readers import read_log
    from .startup import announce_compilation, ensure_kernels
    from .writers.atomic import prepare_output_file

    win = _parse_window(window) if window else None
    if output:
        prepare_output_file(output)  # before the work, not after it
    cfg = load_config(config_path, preset)
    say = lambda text: click.echo(text, err=True)  # noqa: E731
    cold = announce_compilation(say)  # before the reader compiles its part
    log = read_log(log_path, read_options(**read_kw))
    if cold:
        ensure_kernels(say, announce=False)
    # the IMU `solve` would choose (several IMUs, none named): align and solve agree
    al = align(log, config=cfg, heading_source=heading_source, initial_yaw_deg=initial_yaw,
               initial_yaw_sigma_deg=initial_yaw_sigma, window=win,
               choose=read_kw.get("imu") is None)
    text = json.dumps(alignment_json(al), indent=2)
    if output:
        with atomic_file(output) as tmp:
            tmp.write_text(text + "\n")
    click.echo(text if as_json else format_alignment(al))
    if not as_json and getattr(al, "imu", None) and len([log.imu, *log.other_imus]) > 1:
        click.echo(f"IMU: {al.imu}" + (" (of several, the one that fits the GNSS best, as solve "
                                       "chooses; --imu N pins one)" if al.imu_choice else ""))


@cli.command("export")
@click.argument("run", type=click.Path(exists=True, file_okay=False))
@click.option("--format", "formats", required=True, metavar="FORMATS",
              help="kml, gpx, geojson, parquet (comma-separated)")
def export_command(run, formats):
    """Write the track of a solve output folder RUN as KML, GPX, GeoJSON or Parquet (into RUN)."""
    from .writers.export import export_run, parse_formats

    formats = parse_formats(formats)
    files = export_run(run, formats)
    click.echo(f"wrote {', '.join(p.name for p in files)} to {run}/")


def main():
    """The ``insproc`` command (the console script and ``python -m insproc``)."""
    try:
        cli(prog_name="insproc")
    except SystemExit as exc:
        if exc.code in (0, None):
            _exit_now()
        raise


def _exit_now() -> None:
    """End the process at once after a command that succeeded: its files are written and
    closed, and the interpreter's teardown (every module, array and compiled kernel freed one
    by one: 0.5-0.9 CPU-s after a solve, seconds of wall time on a loaded machine) does
    nothing a user can see. The atexit handlers (temporary folders' finalizers among them)
    still run and the standard streams are flushed; exit status 0."""
    import atexit

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or broken: nothing more can reach it
            pass
    os._exit(0)


if __name__ == "__main__":
    main()
