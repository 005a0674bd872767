"""insproc: post-processor for inertial navigation logs.

Conventions used everywhere inside the package (readers convert to these at the boundary):

* body frame: forward-right-down (FRD);
* navigation frame: local north-east-down (NED);
* ellipsoid: WGS84, geodetic latitude/longitude in radians, ellipsoidal height in metres;
* attitude: ZYX Euler angles (yaw, pitch, roll) in radians, yaw clockwise from true north,
  pitch nose-up positive, roll right-wing-down positive; quaternions are scalar-first and
  rotate body vectors into the navigation frame;
* a level IMU at rest measures specific force of about (0, 0, -9.8) m/s^2;
* SI units and seconds; degrees appear only in files and on the terminal.

The Python API (:mod:`insproc.api`, imported on first use so that ``import insproc`` stays
cheap): :func:`read_log`, :func:`align`, :func:`solve` (the solution as pandas DataFrames plus
the summary dict), :func:`diagnose`.
"""

__version__ = "0.1.0"

from pathlib import Path as _Path

from .kernel_cache import use_source_keyed_cache as _use_source_keyed_cache

# Before any compiled kernel is decorated: a cache keyed by all sources never goes stale.
KERNEL_CACHE_DIR = _use_source_keyed_cache(_Path(__file__).parent)

__all__ = ["read_log", "align", "solve", "diagnose", "Solution", "KERNEL_CACHE_DIR",
           "__version__"]
_API = ("read_log", "align", "solve", "diagnose", "Solution")


def __getattr__(name: str):
    # the API pulls in numpy, pandas and the estimator: only when it is used
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'insproc' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
