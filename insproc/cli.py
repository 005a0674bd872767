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


def read_options(imu=None, imu_rotation=None, accel_unit=None, gyro_unit=None, **topics):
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
    return ReadOptions(imu=imu, imu_rotation_deg=rot, accel_unit=accel_unit,
                       gyro_unit=gyro_unit, **topics)


def reader_options(f):
    """Decorator adding the options that choose how a log is read."""
    f = click.option("--gyro-unit", type=click.Choice(["deg/s", "rad/s"]), default=None,
                     help="unit the log's gyro really stores, when the reader got it wrong")(f)
    f = click.option("--accel-unit", type=click.Choice(["g", "mg", "m/s^2"]), default=None,
                     help="unit the log's accelerometer really stores, when the reader got "
                          "it wrong")(f)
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
