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


def _parse_window(text):
    try:
        start, end = (float(x) for x in text.split(","))
    except ValueError:
        raise InsprocError(f"--window '{text}': give START,END in seconds, e.g. 5,25") from None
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
              type=click.Choice(["auto", "gnss-dual", "mag", "gyrocompass", "motion"]),
              help="where the heading comes from")
@click.option("--initial-yaw", type=float, default=None, metavar="DEG",
              help="heading given by the user, degrees clockwise from true north")
@click.option("--initial-yaw-sigma", type=float, default=None, metavar="DEG",
              help="1-sigma of --initial-yaw, degrees (default 10)")
@click.option("--window", default=None, metavar="START,END",
              help="align on this period (seconds on the log clock) instead of the detected one")
def align_command(log_path, imu, imu_rotation, as_json, output, preset, config_path,
                  heading_source, initial_yaw, initial_yaw_sigma, window):
    """Find the stationary periods, level, find the heading and the initial sensor errors."""
    import json
    import math
    import os
    import tempfile

    from .config import load_config
    from .estimation.align import align, format_alignment
    from .readers import read_log

    win = _parse_window(window) if window else None
    cfg = load_config(config_path, preset)
    log = read_log(log_path, read_options(imu=imu, imu_rotation=imu_rotation))
    al = align(log, cfg.imu, heading_source=heading_source,
               initial_yaw=None if initial_yaw is None else math.radians(initial_yaw),
               initial_yaw_sigma=None if initial_yaw_sigma is None
               else math.radians(initial_yaw_sigma), window=win)
    text = json.dumps(al.to_json_dict(), indent=2)
    if output:
        folder = os.path.dirname(os.path.abspath(output))
        fd, tmp = tempfile.mkstemp(prefix=".align-", suffix=".json", dir=folder)
        with os.fdopen(fd, "w") as fh:
            fh.write(text + "\n")
        os.replace(tmp, output)
    click.echo(text if as_json else format_alignment(al))
