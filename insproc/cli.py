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


@cli.command("diagnose")
@click.argument("run", type=click.Path(exists=True))
@click.option("--json", "as_json", is_flag=True, help="print the diagnosis as JSON")
@click.option("--html", "html_path", type=click.Path(dir_okay=False), default=None,
              metavar="FILE", help="also write an HTML report with plots to FILE")
def diagnose_cmd(run, as_json, html_path):
    """Can this trajectory be trusted? RUN is the output folder of 'insproc solve'."""
    import json as _json

    from .diagnostics import diagnose, format_diagnosis
    from .writers.run import is_run_dir, load_reference, load_run, to_json

    if not is_run_dir(run):
        raise InsprocError(
            f"{run}: not an output folder of 'insproc solve' (no summary.json); run "
            f"'insproc solve' on the log first and give its output folder")
    result = load_run(run)
    reference, truth = load_reference(run, "reference"), load_reference(run, "truth")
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


def main():
    cli(prog_name="insproc")


if __name__ == "__main__":
    main()
