"""Command-line interface: parses options, calls the library, prints. No mathematics here."""

from __future__ import annotations

import sys

import click

from . import __version__
from .errors import InsprocError


class _Group(click.Group):
    """Turns InsprocError into one line on stderr and exit status 2, never a traceback."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except InsprocError as exc:
            click.echo(f"insproc: error: {exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("insproc: interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="insproc")
def cli():
    """insproc: post-process inertial navigation logs (align, solve, diagnose)."""


def read_options(imu=None, imu_rotation=None, **topics):
    """ReadOptions from the common reader options of the commands."""
    from .readers import ReadOptions

    rot = None
    if imu_rotation:
        try:
            rot = tuple(float(x) for x in imu_rotation.split(","))
            assert len(rot) == 3
        except (ValueError, AssertionError):
            raise InsprocError(
                f"--imu-rotation '{imu_rotation}': give roll,pitch,yaw in degrees, e.g. 0,0,90"
            ) from None
    return ReadOptions(imu=imu, imu_rotation_deg=rot, **topics)


def reader_options(f):
    """Decorator adding the options that choose how a log is read."""
    f = click.option("--imu-rotation", default=None, metavar="R,P,Y",
                     help="attitude of the IMU sensor frame in the body FRD frame, degrees "
                          "(roll,pitch,yaw), for rotated mountings")(f)
    f = click.option("--imu", type=int, default=None, metavar="N",
                     help="which IMU instance to use (0-based); default: the best one")(f)
    return f


def main():
    cli(prog_name="insproc")


if __name__ == "__main__":
    main()


# ---- insproc simulate -------------------------------------------------------------------------

def _parse_pair(text: str, option: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise InsprocError(f"{option} '{text}': give two numbers START,DURATION in seconds, "
                           "e.g. 120,30") from None
    return a, b


@cli.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--scenario", type=click.Choice(["stationary", "racetrack", "coning", "sideways"]),
              default="racetrack", show_default=True, help="trajectory to simulate")
@click.option("--duration", type=float, default=300.0, show_default=True, help="seconds")
@click.option("--imu-rate", type=float, default=200.0, show_default=True, help="IMU rate, Hz")
@click.option("--gnss-rate", type=float, default=10.0, show_default=True,
              help="GNSS rate, Hz (0: no GNSS)")
@click.option("--preset", default="consumer", show_default=True,
              help="IMU error grade: consumer, industrial, tactical, navigation, or perfect")
@click.option("--seed", type=int, default=0, show_default=True, help="random seed")
@click.option("--gnss-outage", "outages", multiple=True, metavar="START,DURATION",
              help="GNSS outage window in seconds (repeatable)")
@click.option("--lever-arm", default="0,0,0", show_default=True, metavar="X,Y,Z",
              help="GNSS antenna position in body FRD, metres")
@click.option("--rates", is_flag=True, help="write IMU rates instead of increments")
@click.option("--truth-rate", type=float, default=None,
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
    try:
        lever = tuple(float(x) for x in lever_arm.split(","))
        assert len(lever) == 3
    except (ValueError, AssertionError):
        raise InsprocError(f"--lever-arm '{lever_arm}': give x,y,z in metres, e.g. 0.3,0,-0.1"
                           ) from None
    gnss = sim.GnssModel(lever_arm_m=lever,
                         outages=[_parse_pair(o, "--gnss-outage") for o in outages])
    stride = 1 if truth_rate is None else max(int(round(imu_rate / truth_rate)), 1)
    trajectory = sim.SCENARIOS[scenario](duration)
    log = sim.simulate(trajectory, imu_model, imu_rate_hz=imu_rate,
                       gnss_rate_hz=gnss_rate or None, seed=seed, increments=not rates,
                       gnss=gnss)
    t_sim = time.perf_counter() - wall
    command = (f"insproc simulate {outdir} --scenario {scenario} --duration {duration:g} "
               f"--imu-rate {imu_rate:g} --gnss-rate {gnss_rate:g} --preset {preset} "
               f"--seed {seed}" + "".join(f" --gnss-outage {o}" for o in outages)
               + (f" --lever-arm {lever_arm}" if any(lever) else "")
               + (" --rates" if rates else "")
               + (f" --truth-rate {truth_rate:g}" if truth_rate else ""))
    readme = folder_readme(log, command=command, truth_stride=stride)
    files = write_csv_log(log, outdir, force=force, readme=readme, truth_stride=stride)
    click.echo(f"simulated {scenario}: {duration:g} s, {len(log.imu)} IMU samples, "
               f"{0 if log.gnss is None else len(log.gnss)} GNSS fixes in {t_sim:.1f} s; "
               f"wrote {', '.join(p.name for p in files)} to {outdir} "
               f"({time.perf_counter() - wall:.1f} s total)")
