"""Simulation: exact truth, IMU and GNSS from an analytic trajectory, with the IMU error model.

This module is the independent truth the navigation code is tested against, so nothing in it
uses a strapdown algorithm. A trajectory is described in continuous time by smooth functions
with known derivatives: the attitude (body FRD to NED) with its body rate relative to NED, and
the NED velocity with its derivative. From those:

* position follows by integrating ``lat' = vN/(R_M+h)``, ``lon' = vE/((R_N+h) cos lat)``,
  ``h' = -vD`` on the WGS84 ellipsoid (Gauss-Legendre quadrature on a fine grid, iterated to
  machine precision, then cubic Hermite interpolation with the exact derivatives);
* the specific force is ``f_n = dv/dt + (2 w_ie + w_en) x v - g_n`` with normal gravity
  ``g_n = (0, 0, gravity(lat, h))``, and ``f_b = C_bn^T f_n``;
* the angular rate is ``w_ib_b = w_nb_b + C_bn^T (w_ie + w_en)``;
* integrating sensors output ``delta-angle = integral of w_ib_b dt`` and ``delta-velocity =
  integral of f_b dt`` over each sample interval, computed by Gauss-Legendre quadrature on
  sub-intervals split at every point where the trajectory description is not smooth, so the
  increments are exact to rounding.

The IMU error model (:class:`insproc.config.ImuModel`) and the GNSS model are then applied with
a seeded :class:`numpy.random.Generator`. :func:`simulate` does all of it and returns a
:class:`insproc.log.Log` with the truth in ``Log.truth`` and the true sensor errors in
``Log.metadata``. Conventions as everywhere in insproc: body FRD, NED, WGS84, SI, radians.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numba import njit
from scipy.interpolate import CubicHermiteSpline
from scipy.signal import lfilter

from .config import DEG, ImuModel
from .log import BaroData, GnssData, ImuData, Log, MagData, Trajectory
from .nav.earth import OMEGA_IE, ecef_to_lla, gravity, lla_to_ecef, radii

#: default starting point: near Zurich, 500 m ellipsoidal height
DEFAULT_LLA = (47.4 * DEG, 8.5 * DEG, 500.0)
#: standard gravity used only to shape coordinated-turn bank angles (not physics)
_G_BANK = 9.80665
#: default Earth magnetic field in NED, tesla (roughly central Europe)
DEFAULT_MAG_NED_T = (21.5e-6, 0.8e-6, 43.0e-6)


# ----------------------------------------------------------------------------------------------
# Smooth one-dimensional profiles
# ----------------------------------------------------------------------------------------------

class BlendedProfile:
    """A value that is constant except for raised-cosine transitions between levels.

    ``transitions`` are ``(t_start, duration, new_value)`` in time order and must not overlap.
    During a transition the value follows ``old + (new - old) * (1 - cos(pi u)) / 2`` with
    ``u = (t - t_start) / duration``, so value and first derivative are continuous everywhere;
    :meth:`breakpoints` lists where higher derivatives jump. :meth:`integral` is the exact
    integral from ``t_ref``.
    """

    def __init__(self, initial: float, transitions=(), t_ref: float = 0.0):
        self.initial = float(initial)
        self.t_ref = float(t_ref)
        trans = sorted((float(a), float(b), float(c)) for a, b, c in transitions)
        for (t0, d0, _), (t1, _, _) in zip(trans, trans[1:]):
            if t1 < t0 + d0 - 1e-12:
                raise ValueError(f"profile transitions overlap at t={t1} s")
        if any(d <= 0.0 for _, d, _ in trans):
            raise ValueError("profile transition durations must be positive")
        # A dummy first transition at t_ref (zero change) makes every time fall in a segment.
        starts = [self.t_ref] + [t for t, _, _ in trans]
        durations = [1.0] + [d for _, d, _ in trans]
        values = [self.initial, self.initial] + [v for _, _, v in trans]
        self._start = np.array(starts)
        self._dur = np.array(durations)
        self._before = np.array(values[:-1])
        self._delta = np.diff(values)
        # integral from t_ref to the start of each segment; every transition is complete
        # before the next segment starts (no overlap), so the blend contributes delta*(L - d/2)
        seg_len = np.diff(self._start)
        seg_int = (self._before[:-1] * seg_len
                   + self._delta[:-1] * (seg_len - 0.5 * self._dur[:-1]))
        self._int_start = np.concatenate([[0.0], np.cumsum(seg_int)])
        #: the segment table the compiled kernels read
        self.table = np.ascontiguousarray(np.stack(
            [self._start, self._dur, self._before, self._delta, self._int_start]))
        self._transitions = trans

    @property
    def transitions(self) -> list[tuple[float, float, float]]:
        return list(self._transitions)

    def breakpoints(self) -> np.ndarray:
        """Times (s) at which the profile's second derivative jumps."""
        return np.array(sorted({x for t, d, _ in self._transitions for x in (t, t + d)}))

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first derivative (per second) and integral from ``t_ref`` at times ``t``."""
        t = np.asarray(t, dtype=float)
        flat = np.ascontiguousarray(t, dtype=float).ravel()
        out = _profile_kernel(flat, self.table)
        return tuple(o.reshape(t.shape) for o in out)

    def value(self, t) -> np.ndarray:
        return self.evaluate(t)[0]

    def rate(self, t) -> np.ndarray:
        """First time derivative (value units per second)."""
        return self.evaluate(t)[1]

    def integral(self, t) -> np.ndarray:
        """Integral of the value from ``t_ref`` to ``t`` (value units times seconds)."""
        return self.evaluate(t)[2]


@njit(cache=True, error_model="numpy")
def _profile_point(tab, t):
    """Value, rate and integral of a :class:`BlendedProfile` at one time, from its table
    (rows: segment start, duration, value before, change, integral at start)."""
    j = max(np.searchsorted(tab[0], t, side="right") - 1, 0)
    s, d, before, delta = t - tab[0, j], tab[1, j], tab[2, j], tab[3, j]
    if s <= 0.0:
        blend, blend_rate, blend_int = 0.0, 0.0, 0.0
    elif s < d:
        phase = np.pi * s / d
        sp = np.sin(phase)
        blend, blend_rate = 0.5 * (1.0 - np.cos(phase)), np.pi / (2.0 * d) * sp
        blend_int = 0.5 * s - d * sp / (2.0 * np.pi)
    else:
        blend, blend_rate, blend_int = 1.0, 0.0, s - 0.5 * d
    return (before + delta * blend, delta * blend_rate,
            tab[4, j] + before * s + delta * blend_int)


@njit(cache=True, error_model="numpy")
def _profile_kernel(t, tab):
    n = t.shape[0]
    value, rate, integral = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        value[k], rate[k], integral[k] = _profile_point(tab, t[k])
    return value, rate, integral


# ----------------------------------------------------------------------------------------------
# Trajectories
# ----------------------------------------------------------------------------------------------

def dcm_from_euler(euler: np.ndarray) -> np.ndarray:
    """(N, 3, 3) body-to-NED direction cosine matrices from (N, 3) roll, pitch, yaw (rad), ZYX."""
    cr, sr = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    cp, sp = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    cy, sy = np.cos(euler[:, 2]), np.sin(euler[:, 2])
    c = np.empty((len(euler), 3, 3))
    c[:, 0, 0] = cp * cy
    c[:, 0, 1] = sr * sp * cy - cr * sy
    c[:, 0, 2] = cr * sp * cy + sr * sy
    c[:, 1, 0] = cp * sy
    c[:, 1, 1] = sr * sp * sy + cr * cy
    c[:, 1, 2] = cr * sp * sy - sr * cy
    c[:, 2, 0] = -sp
    c[:, 2, 1] = sr * cp
    c[:, 2, 2] = cr * cp
    return c


def euler_from_dcm(c: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw (rad, yaw in (-pi, pi]) from (N, 3, 3) body-to-NED matrices."""
    return np.stack([np.arctan2(c[:, 2, 1], c[:, 2, 2]),
                     -np.arcsin(np.clip(c[:, 2, 0], -1.0, 1.0)),
                     np.arctan2(c[:, 1, 0], c[:, 0, 0])], axis=1)


def body_rate_from_euler_rates(euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """Body rate relative to NED, w_nb_b (N, 3) rad/s, from ZYX Euler angles and their rates."""
    cr, sr = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    cp, sp = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    dr, dp, dy = euler_rate[:, 0], euler_rate[:, 1], euler_rate[:, 2]
    return np.stack([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp], axis=1)


@dataclass
class TrajectoryModel(ABC):
    """Base of the analytic trajectory descriptions; times in seconds on [t_start, t_end].

    Subclasses implement :meth:`motion`. When :attr:`euler_form` is true the attitude comes as
    ZYX Euler angles and their time derivatives, otherwise as the body-to-NED matrix and the
    body rate relative to NED.
    """

    lla0: np.ndarray
    t_start: float
    t_end: float
    name: str = "trajectory"

    euler_form: ClassVar[bool] = True

    def breakpoints(self) -> np.ndarray:
        """Times where the description's higher derivatives jump (quadrature splits there)."""
        return np.empty(0)

    @abstractmethod
    def motion(self, t: np.ndarray):
        """``(att, att_rate, vel, acc)`` at times ``t``: attitude as (N, 3) roll, pitch, yaw (rad)
        with (N, 3) Euler rates (rad/s) when :attr:`euler_form`, else (N, 3, 3) body-to-NED
        matrices with (N, 3) w_nb_b (rad/s); NED velocity (N, 3) m/s and its derivative m/s^2.
        Every trajectory kind defines it."""

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body-to-NED DCM (N, 3, 3) and body rate relative to NED w_nb_b (N, 3), rad/s."""
        att, att_rate = self.motion(t)[:2]
        if self.euler_form:
            return dcm_from_euler(att), body_rate_from_euler_rates(att, att_rate)
        return att, att_rate

    def velocity(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NED velocity (N, 3) m/s and its time derivative (N, 3) m/s^2."""
        return self.motion(t)[2:]

    def euler(self, t: np.ndarray) -> np.ndarray:
        """Roll, pitch, yaw (N, 3) in rad, yaw wrapped to (-pi, pi]."""
        att = self.motion(t)[0]
        if not self.euler_form:
            return euler_from_dcm(att)
        att = att.copy()
        att[:, 2] = np.angle(np.exp(1j * att[:, 2]))
        return att


@dataclass
class CourseTrajectory(TrajectoryModel):
    """A vehicle following a course: horizontal speed along a course angle, vertical speed, and
    an attitude given by smooth Euler angle profiles.

    course = ``course0 + integral(course_rate)``; velocity NED = ``(s cos(course), s sin(course),
    -climb)``; yaw = course + ``yaw_offset`` (a crab angle: non-zero means the vehicle does not
    move along its nose); pitch from ``pitch``; roll from ``roll`` or, when ``coordinated_roll``,
    the bank angle of a coordinated turn ``atan(s * course_rate / g)``.
    """

    speed: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    course_rate: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    course0: float = 0.0
    climb: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    yaw_offset: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    pitch: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    roll: BlendedProfile = field(default_factory=lambda: BlendedProfile(0.0))
    coordinated_roll: bool = False

    def breakpoints(self) -> np.ndarray:
        profiles = [self.speed, self.course_rate, self.climb, self.yaw_offset, self.pitch,
                    self.roll]
        return np.unique(np.concatenate([p.breakpoints() for p in profiles] + [np.empty(0)]))

    def motion(self, t):
        t = np.ascontiguousarray(t, dtype=float)
        tables = (self.speed.table, self.course_rate.table, self.climb.table,
                  self.yaw_offset.table, self.pitch.table, self.roll.table)
        return _course_kernel(t, tables, self.course0, self.coordinated_roll)


@njit(cache=True, error_model="numpy")
def _course_kernel(t, tables, course0, coordinated_roll):
    n = t.shape[0]
    euler, euler_rate = np.empty((n, 3)), np.empty((n, 3))
    vel, acc = np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        s, ds, _ = _profile_point(tables[0], t[k])
        r, dr, course = _profile_point(tables[1], t[k])
        climb, dclimb, _ = _profile_point(tables[2], t[k])
        off, doff, _ = _profile_point(tables[3], t[k])
        pitch, dpitch, _ = _profile_point(tables[4], t[k])
        if coordinated_roll:
            x = s * r / _G_BANK
            roll, droll = np.arctan(x), (ds * r + s * dr) / _G_BANK / (1.0 + x * x)
        else:
            roll, droll, _ = _profile_point(tables[5], t[k])
        course += course0
        cc, sc = np.cos(course), np.sin(course)
        euler[k, 0], euler[k, 1], euler[k, 2] = roll, pitch, course + off
        euler_rate[k, 0], euler_rate[k, 1], euler_rate[k, 2] = droll, dpitch, r + doff
        vel[k, 0], vel[k, 1], vel[k, 2] = s * cc, s * sc, 0.0 - climb
        acc[k, 0], acc[k, 1] = ds * cc - s * r * sc, ds * sc + s * r * cc
        acc[k, 2] = 0.0 - dclimb
    return euler, euler_rate, vel, acc


@dataclass
class ConingTrajectory(TrajectoryModel):
    """Classic coning at a fixed position: ``C_bn(t) = Rz(yaw0) Rz(W t) Rx(beta) Rz(-W t)``.

    The body z axis describes a cone of half-angle ``beta`` about the local vertical at angular
    frequency ``W = 2 pi frequency``. The body rate relative to NED is exactly
    ``w_nb_b = W (-sin(beta) sin(W t), sin(beta) cos(W t), cos(beta) - 1)``: two rotating
    components and the constant coning drift about z.
    """

    half_angle: float = 1.0 * DEG
    frequency_hz: float = 1.0
    yaw0: float = 0.0

    euler_form: ClassVar[bool] = False

    def motion(self, t):
        t = np.asarray(t, dtype=float)
        w = 2.0 * np.pi * self.frequency_hz
        b = self.half_angle
        a = w * t
        ca, sa = np.cos(a), np.sin(a)
        cb, sb = math.cos(b), math.sin(b)
        # Rz(a) Rx(b) Rz(-a), written out
        c = np.empty((len(t), 3, 3))
        c[:, 0, 0] = ca * ca + sa * sa * cb
        c[:, 0, 1] = ca * sa * (1.0 - cb)
        c[:, 0, 2] = sa * sb
        c[:, 1, 0] = ca * sa * (1.0 - cb)
        c[:, 1, 1] = sa * sa + ca * ca * cb
        c[:, 1, 2] = -ca * sb
        c[:, 2, 0] = -sa * sb
        c[:, 2, 1] = ca * sb
        c[:, 2, 2] = cb
        if self.yaw0:
            cy, sy = math.cos(self.yaw0), math.sin(self.yaw0)
            rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
            c = np.einsum("ij,njk->nik", rz, c)
        w_nb = np.stack([-w * sb * sa, w * sb * ca, np.full_like(t, w * (cb - 1.0))], axis=1)
        return c, w_nb, np.zeros((len(t), 3)), np.zeros((len(t), 3))


@dataclass
class OffsetTrajectory(TrajectoryModel):
    """The motion of a point fixed to another trajectory's body at ``offset_b`` (body FRD, m),
    e.g. an IMU mounted ahead of the rear axle of a car whose axle follows ``base``.

    Same attitude as ``base``; velocity ``v + C (w_nb x d)`` and acceleration
    ``a + C (w_nb x (w_nb x d) + dw_nb/dt x d)``. The transport rate's share of the point's
    velocity (``w_en x C d``, about 1e-6 m/s for metres of offset) is left out, so the point
    moves rigidly with the body relative to the local level frame. ``dw_nb/dt`` is a
    difference quotient of the exact rate over ``1e-6`` s, one-sided next to the base's
    breakpoints (where the angular acceleration jumps), so it is exact to about 1e-9 rad/s^2.
    """

    base: TrajectoryModel | None = None
    offset_b: tuple = (0.0, 0.0, 0.0)

    _STEP: ClassVar[float] = 1e-6

    @property
    def euler_form(self) -> bool:  # type: ignore[override]
        return self.base.euler_form

    def breakpoints(self) -> np.ndarray:
        return self.base.breakpoints()

    def motion(self, t):
        t = np.asarray(t, dtype=float)
        att, att_rate, vel, acc = self.base.motion(t)
        d = np.asarray(self.offset_b, dtype=float)
        c, w = self.base.attitude(t)
        h = self._STEP
        # stencil direction: central, or away from a breakpoint closer than 2 h
        bp = np.asarray(self.base.breakpoints(), dtype=float)
        side = np.zeros(len(t))
        if len(bp):
            i = np.searchsorted(bp, t)
            lo, hi = bp[np.maximum(i - 1, 0)], bp[np.minimum(i, len(bp) - 1)]
            nearest = np.where(np.abs(t - lo) < np.abs(t - hi), lo, hi)
            side = np.where(np.abs(t - nearest) < 2.0 * h, np.where(t >= nearest, 1.0, -1.0), 0.0)
        w_p1 = self.base.attitude(t + h * np.where(side == 0.0, 1.0, side))[1]
        w_p2 = self.base.attitude(t + 2.0 * h * side)[1]  # == w where side is 0
        w_m1 = self.base.attitude(t - h * (side == 0.0))[1]
        central = (w_p1 - w_m1) / (2.0 * h)
        one_sided = (4.0 * w_p1 - 3.0 * w - w_p2) / (2.0 * h) * side[:, None]
        w_dot = np.where((side == 0.0)[:, None], central, one_sided)
        wxd = np.cross(w, d)
        vel = vel + np.einsum("nij,nj->ni", c, wxd)
        acc = acc + np.einsum("nij,nj->ni", c, np.cross(w, wxd) + np.cross(w_dot, d))
        return att, att_rate, vel, acc


class CourseBuilder:
    """Builds a :class:`CourseTrajectory` from manoeuvres executed one after another.

    >>> b = CourseBuilder(lla0=DEFAULT_LLA)
    >>> b.wait(30).accelerate(10, 5).straight(20).turn(np.pi / 2, rate=0.3, blend_s=2)
    """

    def __init__(self, lla0=DEFAULT_LLA, course0: float = 0.0, t_start: float = 0.0,
                 yaw_offset: float = 0.0, roll: float = 0.0, pitch: float = 0.0,
                 coordinated_roll: bool = False, speed: float = 0.0):
        self.lla0 = np.asarray(lla0, dtype=float)
        self.course0 = course0
        self.t_start = self.t = float(t_start)
        self.coordinated_roll = coordinated_roll
        self._initial = {"speed": float(speed), "course_rate": 0.0, "climb": 0.0,
                         "yaw_offset": yaw_offset, "pitch": pitch, "roll": roll}
        self._trans: dict[str, list] = {k: [] for k in self._initial}
        self._level = dict(self._initial)

    def _change(self, what: str, value: float, duration: float, start: float | None = None):
        start = self.t if start is None else start
        if value != self._level[what]:
            self._trans[what].append((start, duration, value))
            self._level[what] = value

    def wait(self, duration_s: float) -> "CourseBuilder":
        """Keep every profile at its current level (standing still if the speed is zero)."""
        self.t += duration_s
        return self

    straight = wait

    def accelerate(self, to_speed: float, duration_s: float) -> "CourseBuilder":
        """Change horizontal speed smoothly to ``to_speed`` (m/s) over ``duration_s``."""
        self._change("speed", to_speed, duration_s)
        self.t += duration_s
        return self

    def climb(self, to_rate: float, duration_s: float) -> "CourseBuilder":
        """Change the climb rate (m/s, up positive) smoothly over ``duration_s``."""
        self._change("climb", to_rate, duration_s)
        self.t += duration_s
        return self

    def set_attitude(self, what: str, value: float, duration_s: float) -> "CourseBuilder":
        """Blend ``yaw_offset``, ``pitch`` or ``roll`` (rad) to ``value`` over ``duration_s``."""
        self._change(what, value, duration_s)
        self.t += duration_s
        return self

    def turn(self, angle: float, rate: float, blend_s: float = 2.0) -> "CourseBuilder":
        """Change the course by ``angle`` (rad, positive clockwise seen from above) at peak
        course rate ``rate`` (rad/s), ramping the rate in and out over ``blend_s`` each."""
        rate = abs(rate) * np.sign(angle)
        hold = abs(angle) / abs(rate) - blend_s
        if hold < 0.0:
            raise ValueError("turn too short for its blend time; lower the rate or the blend")
        self._change("course_rate", rate, blend_s)
        self.t += blend_s + hold
        self._change("course_rate", 0.0, blend_s)
        self.t += blend_s
        return self

    def new_direction(self, angle: float, duration_s: float) -> "CourseBuilder":
        """At standstill, point the course ``angle`` (rad) elsewhere over ``duration_s`` while
        the yaw offset turns back by as much, so the nose ends where it was (a multicopter that
        next translates in another direction without yawing; the yaw wobbles in between)."""
        rate = angle / (0.5 * duration_s)
        self._change("course_rate", rate, 0.5 * duration_s)
        self._change("yaw_offset", self._level["yaw_offset"] - angle, duration_s)
        self.t += 0.5 * duration_s
        self._change("course_rate", 0.0, 0.5 * duration_s)
        self.t += 0.5 * duration_s
        return self

    def build(self, t_end: float | None = None, name: str = "course") -> CourseTrajectory:
        t_end = self.t if t_end is None else t_end
        prof = {k: BlendedProfile(self._initial[k], self._trans[k], self.t_start)
                for k in self._initial}
        return CourseTrajectory(lla0=self.lla0, t_start=self.t_start, t_end=float(t_end),
                                name=name, course0=self.course0,
                                coordinated_roll=self.coordinated_roll, **prof)


# ----------------------------------------------------------------------------------------------
# Scenario builders
# ----------------------------------------------------------------------------------------------

def _lla(lat, lon, h):
    return np.array([lat, lon, h], dtype=float)


def stationary(duration_s: float, lat: float = DEFAULT_LLA[0], lon: float = DEFAULT_LLA[1],
               h: float = DEFAULT_LLA[2], roll: float = 0.0, pitch: float = 0.0,
               yaw: float = 0.0) -> CourseTrajectory:
    """A vehicle at rest at (lat, lon rad, h m) with constant attitude (rad)."""
    return CourseBuilder(_lla(lat, lon, h), yaw_offset=yaw, roll=roll, pitch=pitch).build(
        duration_s, name="stationary")


def racetrack(duration_s: float, lat: float = DEFAULT_LLA[0], lon: float = DEFAULT_LLA[1],
              h: float = DEFAULT_LLA[2], yaw0: float = 0.0, wait_s: float = 30.0,
              speed: float = 15.0, turn_speed: float = 8.0, straight_m: float = 250.0,
              radius_m: float = 30.0, accel_s: float = 6.0, blend_s: float = 2.0,
              coordinated_roll: bool = False) -> CourseTrajectory:
    """Laps of a racetrack: stand still ``wait_s`` (for levelling), then repeatedly accelerate
    to ``speed``, cruise a straight, brake to ``turn_speed`` and drive a 180-degree turn of
    radius ``radius_m`` to the right; stops at ``duration_s``. ``coordinated_roll`` banks
    into the turns like a drone or aircraft."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, coordinated_roll=coordinated_roll)
    b.wait(wait_s)
    cruise_s = max(straight_m / speed - accel_s, 1.0)
    while b.t < duration_s:
        b.accelerate(speed, accel_s).straight(cruise_s).accelerate(turn_speed, accel_s)
        b.turn(np.pi, turn_speed / radius_m, blend_s)
    return b.build(duration_s, name="racetrack")


def sideways(duration_s: float, lat: float = DEFAULT_LLA[0], lon: float = DEFAULT_LLA[1],
             h: float = DEFAULT_LLA[2], yaw0: float = 0.0, crab: float = np.pi / 2,
             wait_s: float = 30.0, speed: float = 4.0, leg_s: float = 20.0,
             turn_rate: float = 0.2, accel_s: float = 4.0) -> CourseTrajectory:
    """A vehicle that translates sideways: the velocity is ``crab`` (rad, default 90 degrees,
    i.e. to the vehicle's left) away from the nose. After standing still for ``wait_s`` it
    drives a square pattern of ``leg_s`` legs with 90-degree course changes, stopping and
    restarting every other leg. Heading is ``yaw0``; the course is ``yaw0 - crab``."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0 - crab, yaw_offset=crab)
    b.wait(wait_s)
    leg = 0
    while b.t < duration_s:
        b.accelerate(speed, accel_s).straight(leg_s)
        if leg % 2:
            b.accelerate(0.0, accel_s).wait(2.0).accelerate(speed, accel_s)
        b.turn(np.pi / 2, turn_rate, min(2.0, 0.5 * np.pi / 2 / turn_rate))
        leg += 1
    return b.build(duration_s, name="sideways")


def coning(duration_s: float, half_angle: float = 1.0 * DEG, frequency: float = 1.0,
           lat: float = DEFAULT_LLA[0], lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
           yaw0: float = 0.0) -> ConingTrajectory:
    """Classic coning at rest: the body z axis circles the vertical with half-angle
    ``half_angle`` (rad) at ``frequency`` (Hz). See :class:`ConingTrajectory`."""
    return ConingTrajectory(lla0=_lla(lat, lon, h), t_start=0.0, t_end=float(duration_s),
                            name="coning", half_angle=half_angle, frequency_hz=frequency,
                            yaw0=yaw0)


def offset_point(trajectory: TrajectoryModel, offset_b) -> OffsetTrajectory:
    """The trajectory of the point ``offset_b`` (body FRD, m) from ``trajectory``'s point, e.g.
    ``offset_point(racetrack(600), (1.5, 0, 0))`` for an IMU 1.5 m ahead of a car's rear axle
    (the racetrack has no sideslip at its own point)."""
    return OffsetTrajectory(lla0=np.asarray(trajectory.lla0, dtype=float),
                            t_start=trajectory.t_start, t_end=trajectory.t_end,
                            name=f"{trajectory.name}-offset", base=trajectory,
                            offset_b=tuple(float(x) for x in offset_b))


@dataclass
class GaitTrajectory(TrajectoryModel):
    """A walker: the path of ``base`` (a :class:`CourseTrajectory` whose nose follows its
    course) with the periodic motion of a gait at ``step_hz`` steps per second added: a
    vertical bounce of ``bounce_m`` (m, amplitude), a surge of the forward speed by
    ``surge_m_s`` and a sideways sway of ``sway_m_s`` at half the step rate, and a roll and
    pitch rocking of ``rock`` (rad). Everything is analytic, derivatives included.

    ``still``: (start, end) intervals (s) where the walker stands (the base must stand there
    too): the gait fades out over ``ramp_s`` before each and back in over ``ramp_s`` after
    (a raised-cosine envelope), so the walker is truly at rest in between.
    """

    base: CourseTrajectory | None = None
    step_hz: float = 1.8
    bounce_m: float = 0.03
    surge_m_s: float = 0.15
    sway_m_s: float = 0.08
    rock: float = 1.5 * DEG
    still: tuple = ()
    ramp_s: float = 1.0

    def breakpoints(self) -> np.ndarray:
        corners = [x for t0, t1 in self.still for x in (t0 - self.ramp_s, t0, t1,
                                                         t1 + self.ramp_s)]
        return np.union1d(self.base.breakpoints(), corners)

    def _envelope(self, t):
        """Gait amplitude factor and its first two time derivatives (see ``still``)."""
        e, de, dde = np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
        k = np.pi / self.ramp_s
        for t0, t1 in self.still:
            e[(t >= t0) & (t <= t1)] = 0.0
            for lo, sign in ((t0 - self.ramp_s, 1.0), (t1, -1.0)):
                m = (t > lo) & (t < lo + self.ramp_s)
                x = k * (t[m] - lo)
                e[m] = 0.5 * (1.0 + sign * np.cos(x))
                de[m] = -0.5 * sign * k * np.sin(x)
                dde[m] = -0.5 * sign * k * k * np.cos(x)
        return e, de, dde

    def motion(self, t):
        t = np.asarray(t, dtype=float)
        euler, euler_rate, vel, acc = self.base.motion(t)
        euler, euler_rate, vel, acc = euler.copy(), euler_rate.copy(), vel.copy(), acc.copy()
        w = 2.0 * np.pi * self.step_hz
        ws = 0.5 * w
        st, ct, ss, cs = np.sin(w * t), np.cos(w * t), np.sin(ws * t), np.cos(ws * t)
        e, de, dde = self._envelope(t)
        # forward and lateral velocity offsets in the course frame, and their rates
        fwd, dfwd = e * self.surge_m_s * st, self.surge_m_s * (e * w * ct + de * st)
        lat, dlat = e * self.sway_m_s * ss, self.sway_m_s * (e * ws * cs + de * ss)
        course, dcourse = euler[:, 2], euler_rate[:, 2]
        cc, sc = np.cos(course), np.sin(course)
        vel[:, 0] += fwd * cc - lat * sc
        vel[:, 1] += fwd * sc + lat * cc
        acc[:, 0] += dfwd * cc - dlat * sc - dcourse * (fwd * sc + lat * cc)
        acc[:, 1] += dfwd * sc + dlat * cc + dcourse * (fwd * cc - lat * sc)
        # bounce: height e b sin(w t), so down velocity -b (e w cos(w t) + e' sin(w t))
        vel[:, 2] += -self.bounce_m * (e * w * ct + de * st)
        acc[:, 2] += self.bounce_m * (e * w * w * st - 2.0 * de * w * ct - dde * st)
        euler[:, 0] += e * self.rock * ss
        euler_rate[:, 0] += self.rock * (e * ws * cs + de * ss)
        euler[:, 1] += e * self.rock * st
        euler_rate[:, 1] += self.rock * (e * w * ct + de * st)
        return euler, euler_rate, vel, acc


@dataclass
class Vibration:
    """Engine or propeller vibration felt by the IMU: a sum of sine tones per axis with
    frequencies drawn in ``band_hz`` and random phases, peak amplitude per axis about
    ``gyro_amp_rad_s`` (roll, pitch, yaw rate) and ``accel_amp_m_s2`` (x, y, z). The angular
    amplitude of such a vibration is ~0.01 deg and its displacement micrometres, so the truth
    trajectory does not carry it; the IMU outputs do (exact integrals of the tones over each
    sample interval). Real vibration is not isotropic: the default shakes roll and pitch far
    more than yaw, as on a car."""

    gyro_amp_rad_s: tuple = (3.0 * DEG, 2.0 * DEG, 0.5 * DEG)
    accel_amp_m_s2: tuple = (0.3, 0.3, 0.5)
    band_hz: tuple = (20.0, 40.0)
    tones: int = 3


def vibration_outputs(t_edges: np.ndarray, vib: Vibration, rng: np.random.Generator,
                      increments: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accelerometer outputs of ``vib`` for the intervals between ``t_edges``:
    increments (rad, m/s) or, with ``increments=False``, rates at the interval ends."""
    out = []
    for amp in (vib.gyro_amp_rad_s, vib.accel_amp_m_s2):
        x = np.zeros((len(t_edges) - 1, 3))
        for axis in range(3):
            for _ in range(vib.tones):
                w = 2.0 * np.pi * rng.uniform(*vib.band_hz)
                a = amp[axis] / vib.tones * 1.5
                ph = rng.uniform(0.0, 2.0 * np.pi)
                if increments:
                    x[:, axis] += a / w * (np.cos(w * t_edges[:-1] + ph)
                                           - np.cos(w * t_edges[1:] + ph))
                else:
                    x[:, axis] += a * np.sin(w * t_edges[1:] + ph)
        out.append(x)
    return out[0], out[1]


# Start-up cases (issue 10): logs that do not begin with a long rest. Each builder fills any
# duration with its pattern; 60-300 s keeps them quick to simulate and to solve.

def _drive_pattern(b: CourseBuilder, until: float, speed: float, turn_rate: float,
                   straight_s: float, accel_s: float = 4.0) -> CourseBuilder:
    """Straights and right/left 90-degree turns with speed changes until ``until`` s."""
    k = 0
    while b.t < until - 1e-9:
        b.straight(min(straight_s, max(until - b.t, 0.0)))
        if b.t >= until:
            break
        b.turn((1.0 if k % 3 != 2 else -1.0) * np.pi / 2, turn_rate,
               min(2.0, 0.25 * np.pi / turn_rate))
        b.accelerate(speed * (0.6 if k % 2 else 1.0), accel_s)
        k += 1
    return b


def moving_start(duration_s: float = 120.0, lat: float = DEFAULT_LLA[0],
                 lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
                 yaw0: float = 40.0 * DEG, speed: float = 12.0) -> CourseTrajectory:
    """Already flying at ``speed`` m/s along ``yaw0`` at the first sample (banked turns,
    speed changes), never at rest: logging started in flight."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, coordinated_roll=True, speed=speed)
    return _drive_pattern(b, duration_s, speed, 0.25, 15.0).build(duration_s,
                                                                  name="moving-start")


def end_rest(duration_s: float = 160.0, lat: float = DEFAULT_LLA[0],
             lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2], yaw0: float = -70.0 * DEG,
             start_rest_s: float = 3.0, end_rest_s: float = 60.0,
             speed: float = 6.0) -> CourseTrajectory:
    """A copter that rests ``start_rest_s`` (3 s) at the start, flies (climb, translations,
    banked turns) and lands to rest ``end_rest_s`` (60 s) at the end of ``duration_s``."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, coordinated_roll=True)
    b.wait(start_rest_s).climb(2.0, 3.0).climb(0.0, 3.0).accelerate(speed, 4.0)
    fly_until = duration_s - end_rest_s - 25.0  # a loop of the pattern overruns by <= 13 s
    _drive_pattern(b, fly_until, speed, 0.3, 10.0)
    b.accelerate(0.0, 4.0).climb(-2.0, 3.0).climb(0.0, 3.0)
    return b.build(duration_s, name="end-rest")


def idle_vibration(duration_s: float = 150.0, lat: float = DEFAULT_LLA[0],
                   lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
                   yaw0: float = 120.0 * DEG, idle_s: float = 35.0,
                   speed: float = 12.0) -> CourseTrajectory:
    """A car that idles ``idle_s`` at rest, then drives; simulate it with the engine's
    :class:`Vibration` (see ``SCENARIO_OPTIONS``)."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0)
    b.wait(idle_s).accelerate(speed, 6.0)
    return _drive_pattern(b, duration_s, speed, 0.2, 20.0, 5.0).build(duration_s,
                                                                       name="idle-vibration")


def slow_rover(duration_s: float = 240.0, lat: float = DEFAULT_LLA[0],
               lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
               yaw0: float = 200.0 * DEG, speed: float = 0.3) -> CourseTrajectory:
    """A wheeled rover moving at ``speed`` (0.3 m/s) from the first sample, never at rest:
    long straights and slow 90-degree turns; the nose follows the track."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, speed=speed)
    k = 0
    while b.t < duration_s:
        b.straight(50.0).turn((1.0 if k % 2 == 0 else -1.0) * np.pi / 2, 0.05, 4.0)
        k += 1
    return b.build(duration_s, name="slow-rover")


def pedestrian(duration_s: float = 150.0, lat: float = DEFAULT_LLA[0],
               lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
               yaw0: float = 15.0 * DEG, speed: float = 1.3) -> GaitTrajectory:
    """A walker at ``speed`` from the first sample, turning at street corners, with the
    bounce, surge, sway and rocking of a gait (see :class:`GaitTrajectory`)."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, speed=speed)
    k = 0
    while b.t < duration_s:
        b.straight(25.0).turn((1.0 if k % 3 != 1 else -1.0) * np.pi / 2, 0.6, 1.0)
        k += 1
    base = b.build(duration_s, name="walk")
    return GaitTrajectory(lla0=base.lla0, t_start=base.t_start, t_end=base.t_end,
                          name="pedestrian", base=base)


def copter_hover(duration_s: float = 150.0, lat: float = DEFAULT_LLA[0],
                 lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
                 yaw0: float = 75.0 * DEG, speed: float = 5.0) -> CourseTrajectory:
    """A multicopter (no magnetometer) hovering with spinning propellers from the first sample
    (simulate it with ``SCENARIO_OPTIONS``' vibration), then translating in several directions
    without turning its nose, hovering between legs, and yawing once while hovering."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0)
    b.wait(15.0)
    turns = [np.pi / 2, np.pi / 2, -3.0 * np.pi / 4, np.pi]
    k = 0
    while b.t < duration_s:
        b.accelerate(speed, 4.0).straight(8.0).accelerate(0.0, 4.0).wait(5.0)
        b.new_direction(turns[k % len(turns)], 6.0)
        if k % 3 == 1:
            b.set_attitude("yaw_offset", b._level["yaw_offset"] + np.pi / 3, 6.0)
        b.wait(3.0)
        k += 1
    return b.build(duration_s, name="copter-hover")


def multirotor_yawing(duration_s: float = 300.0, lat: float = DEFAULT_LLA[0],
                      lon: float = DEFAULT_LLA[1], h: float = DEFAULT_LLA[2],
                      yaw0: float = 40.0 * DEG, speed: float = 5.0) -> CourseTrajectory:
    """A multicopter with a magnetometer on a survey: hovering, translating in several
    directions without turning its nose, and turning its nose in yaw while it hovers between
    legs (a different angle each time, so over a few minutes the nose points all round)."""
    b = CourseBuilder(_lla(lat, lon, h), course0=yaw0, yaw_offset=0.0)
    b.wait(15.0)
    turns = [np.pi / 2, -np.pi / 2, 3.0 * np.pi / 4, np.pi]
    yaws = [np.pi / 2, -np.pi / 4, 2.0 * np.pi / 3, -np.pi / 2, np.pi / 3]
    k = 0
    while b.t < duration_s:
        b.accelerate(speed, 4.0).straight(8.0).accelerate(0.0, 4.0).wait(4.0)
        b.new_direction(turns[k % len(turns)], 6.0)
        b.set_attitude("yaw_offset", b._level["yaw_offset"] + yaws[k % len(yaws)], 8.0)
        b.wait(6.0)
        k += 1
    return b.build(duration_s, name="multirotor-yawing")


SCENARIOS = {"stationary": stationary, "racetrack": racetrack, "coning": coning,
             "sideways": sideways, "moving-start": moving_start, "end-rest": end_rest,
             "idle-vibration": idle_vibration, "slow-rover": slow_rover,
             "pedestrian": pedestrian, "copter-hover": copter_hover,
             "multirotor-yawing": multirotor_yawing}
#: the start-up cases, with the duration each is built for, s
STARTUP_SCENARIOS = {"moving-start": 120.0, "end-rest": 160.0, "idle-vibration": 150.0,
                     "slow-rover": 240.0, "pedestrian": 150.0, "copter-hover": 150.0}
#: extra :func:`simulate` arguments of a scenario (sensors that belong to the vehicle)
SCENARIO_OPTIONS = {"idle-vibration": {"vibration": Vibration()},
                    "copter-hover": {"vibration": Vibration(
                        gyro_amp_rad_s=(1.0 * DEG, 1.0 * DEG, 0.5 * DEG),
                        accel_amp_m_s2=(0.5, 0.5, 0.8), band_hz=(30.0, 45.0))}}
SCENARIO_OPTIONS["multirotor-yawing"] = SCENARIO_OPTIONS["copter-hover"]


# ----------------------------------------------------------------------------------------------
# Exact kinematics: position, true sensor outputs
# ----------------------------------------------------------------------------------------------

def _split_grid(t0: float, t1: float, step: float, breakpoints: np.ndarray) -> np.ndarray:
    n = max(int(math.ceil((t1 - t0) / step)), 1)
    grid = np.linspace(t0, t1, n + 1)
    bp = breakpoints[(breakpoints > t0) & (breakpoints < t1)]
    return np.union1d(grid, bp)


def _gauss_nodes(edges: np.ndarray, n_nodes: int):
    """Gauss-Legendre nodes (M, n) and weights (M, n) on each interval between edges."""
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    a, b = edges[:-1, None], edges[1:, None]
    half = 0.5 * (b - a)
    return a + half * (x + 1.0), half * w


def _position_rates(lat, h, vel):
    r_m, r_n = radii(lat)
    return np.stack([vel[..., 0] / (r_m + h), vel[..., 1] / ((r_n + h) * np.cos(lat)),
                     -vel[..., 2]], axis=-1)


class Kinematics:
    """Exact kinematics of a trajectory: position, and the true IMU outputs.

    The position is integrated on a grid of ``grid_step_s`` (plus the trajectory's breakpoints)
    by ``n_nodes``-point Gauss-Legendre quadrature per grid interval, iterating the dependence
    of the radii on latitude to convergence; between grid points it is a cubic Hermite
    interpolant built from the exact position derivatives (interpolation error far below a
    micrometre for vehicle dynamics).
    """

    def __init__(self, trajectory: TrajectoryModel, grid_step_s: float = 0.02,
                 n_nodes: int = 5):
        self.trajectory = trajectory
        tr = trajectory
        self._bps = np.asarray(tr.breakpoints(), dtype=float)
        grid = _split_grid(tr.t_start, tr.t_end, grid_step_s, self._bps)
        nodes, weights = _gauss_nodes(grid, n_nodes)
        v_nodes = tr.velocity(nodes.ravel())[0].reshape(*nodes.shape, 3)
        v_grid = tr.velocity(grid)[0]
        lla0 = np.asarray(tr.lla0, dtype=float)
        lla = np.repeat(lla0[None, :], len(grid), axis=0)
        frac = (nodes - grid[:-1, None]) / np.diff(grid)[:, None]
        for _ in range(4):
            # linear interpolation only feeds the radii and cos(lat): its error is negligible
            lat_n = lla[:-1, None, 0] + frac * np.diff(lla[:, 0])[:, None]
            h_n = lla[:-1, None, 2] + frac * np.diff(lla[:, 2])[:, None]
            rates = _position_rates(lat_n, h_n, v_nodes)
            inc = np.einsum("mn,mnk->mk", weights, rates)
            new = np.empty_like(lla)
            new[0] = lla0
            new[1:] = lla0 + np.cumsum(inc, axis=0)
            converged = np.max(np.abs(new[:, :2] - lla[:, :2])) < 1e-17 and np.max(
                np.abs(new[:, 2] - lla[:, 2])) < 1e-10
            lla = new
            if converged:
                break
        self._spline = CubicHermiteSpline(grid, lla, _position_rates(lla[:, 0], lla[:, 2], v_grid),
                                          axis=0, extrapolate=True)

    def lla(self, t) -> np.ndarray:
        """Geodetic position (N, 3): lat, lon (rad), ellipsoidal height (m)."""
        return self._spline(np.asarray(t, dtype=float))

    def imu_rates(self, t) -> tuple[np.ndarray, np.ndarray]:
        """True angular rate w_ib_b (rad/s) and specific force f_b (m/s^2), (N, 3) each:
        ``f_b = C_bn^T (dv/dt + (2 w_ie + w_en) x v - g_n)``,
        ``w_ib_b = w_nb_b + C_bn^T (w_ie + w_en)``."""
        t = np.asarray(t, dtype=float)
        return self._rates_or_sums(t, np.empty(0), 0)

    def _rates_or_sums(self, t, weights, n_nodes):
        att, att_rate, vel, acc = self.trajectory.motion(t)
        att, att_rate = np.ascontiguousarray(att), np.ascontiguousarray(att_rate)
        if self.trajectory.euler_form:
            args = (att, att_rate, np.empty((0, 3, 3)), np.empty((0, 3)))
        else:
            args = (np.empty((0, 3)), np.empty((0, 3)), att, att_rate)
        return _imu_rates_kernel(*args, vel, acc, self.lla(t), weights, n_nodes)

    def imu_increments(self, t_edges, n_nodes: int = 4, chunk: int = 50_000):
        """True delta-angle (rad) and delta-velocity (m/s) over each interval between
        consecutive ``t_edges``: (len(t_edges) - 1, 3) each.

        Intervals are split at the trajectory's breakpoints so every quadrature sees a smooth
        integrand. ``n_nodes``-point Gauss-Legendre quadrature is exact for polynomials of
        degree ``2 n_nodes - 1``; with the default 4 points the increments agree with 8-point
        quadrature to a few 1e-14 of their size even for 4 Hz coning sampled at 100 Hz.
        """
        t_edges = np.asarray(t_edges, dtype=float)
        n = len(t_edges) - 1
        dtheta, dvel = np.empty((n, 3)), np.empty((n, 3))
        for k0 in range(0, n, chunk):
            k1 = min(k0 + chunk, n)
            e = t_edges[k0:k1 + 1]
            bp = self._bps[(self._bps > e[0]) & (self._bps < e[-1])]
            sub = np.union1d(e, bp) if len(bp) else e
            nodes, weights = _gauss_nodes(sub, n_nodes)
            dth, dv = self._rates_or_sums(nodes.ravel(), weights.ravel(), n_nodes)
            if len(bp):
                first = np.searchsorted(sub, e[:-1])  # sub-interval where each interval starts
                dth, dv = np.add.reduceat(dth, first), np.add.reduceat(dv, first)
            dtheta[k0:k1], dvel[k0:k1] = dth, dv
        return dtheta, dvel

    def truth(self, t) -> Trajectory:
        """Truth Trajectory (lla, vel_ned, euler) at times ``t``."""
        t = np.asarray(t, dtype=float)
        return Trajectory(t, lla=self.lla(t), vel_ned=self.trajectory.velocity(t)[0],
                          euler=self.trajectory.euler(t), name="truth")

    def antenna(self, t, lever_arm_b) -> tuple[np.ndarray, np.ndarray]:
        """Geodetic position (N, 3) and NED velocity (N, 3) of a point at ``lever_arm_b``
        (body FRD, m) from the IMU."""
        t = np.asarray(t, dtype=float)
        lever = np.asarray(lever_arm_b, dtype=float)
        lla = self.lla(t)
        c, w_nb = self.trajectory.attitude(t)
        vel = self.trajectory.velocity(t)[0]
        r_m, r_n = radii(lla[:, 0])
        h = lla[:, 2]
        w_en = np.stack([vel[:, 1] / (r_n + h), -vel[:, 0] / (r_m + h),
                         -vel[:, 1] * np.tan(lla[:, 0]) / (r_n + h)], axis=1)
        lever_n = c @ lever
        if np.any(lever):
            ecef = lla_to_ecef(lla)
            c_ne = _ned_to_ecef_matrices(lla[:, 0], lla[:, 1])
            lla = ecef_to_lla(ecef + np.einsum("nij,nj->ni", c_ne, lever_n))
        # velocity relative to the Earth: v + C_bn (w_eb_b x l), w_eb_b = w_nb_b + C^T w_en
        w_eb = w_nb + np.einsum("nji,nj->ni", c, w_en)
        vel = vel + np.einsum("nij,nj->ni", c, np.cross(w_eb, lever))
        return lla, vel


@njit(cache=True, error_model="numpy")
def _sense(c, w_nb, vel, acc, lat, h, out_w, out_f):
    """True w_ib_b and f_b at one instant from C_bn (3, 3), w_nb_b, NED velocity and its
    derivative, latitude and height; written into ``out_w`` and ``out_f``."""
    r_m, r_n = radii(lat)
    g = gravity(lat, h)
    vn, ve, vd = vel[0], vel[1], vel[2]
    # w_ie + w_en (NED) and 2 w_ie + w_en
    wie_n, wie_d = OMEGA_IE * np.cos(lat), -OMEGA_IE * np.sin(lat)
    wen_n, wen_e, wen_d = ve / (r_n + h), -vn / (r_m + h), -ve * np.tan(lat) / (r_n + h)
    win = (wie_n + wen_n, wen_e, wie_d + wen_d)
    cor = (2.0 * wie_n + wen_n, wen_e, 2.0 * wie_d + wen_d)
    f_n = (acc[0] + cor[1] * vd - cor[2] * ve,
           acc[1] + cor[2] * vn - cor[0] * vd,
           acc[2] + cor[0] * ve - cor[1] * vn - g)
    for i in range(3):  # body components: C_bn^T times the NED vectors
        out_f[i] = c[0, i] * f_n[0] + c[1, i] * f_n[1] + c[2, i] * f_n[2]
        out_w[i] = w_nb[i] + c[0, i] * win[0] + c[1, i] * win[1] + c[2, i] * win[2]


@njit(cache=True, error_model="numpy")
def _imu_rates_kernel(euler, euler_rate, dcm, body_rate, vel, acc, lla, weights, n_nodes):
    """True w_ib_b and f_b at each time; with ``n_nodes`` > 0, instead their quadrature sums
    over consecutive groups of ``n_nodes`` times with ``weights``. The attitude comes as Euler
    angles and rates (N, 3) each, or, when ``euler`` is empty, as ``dcm`` (N, 3, 3) and
    ``body_rate`` w_nb_b (N, 3)."""
    n = vel.shape[0]
    m = n // n_nodes if n_nodes > 0 else n
    w_out, f_out = np.zeros((m, 3)), np.zeros((m, 3))
    c = np.empty((3, 3))
    w_nb = np.empty(3)
    w_k, f_k = np.empty(3), np.empty(3)
    euler_form = euler.shape[0] == n
    for k in range(n):
        if euler_form:
            cr, sr = np.cos(euler[k, 0]), np.sin(euler[k, 0])
            cp, sp = np.cos(euler[k, 1]), np.sin(euler[k, 1])
            cy, sy = np.cos(euler[k, 2]), np.sin(euler[k, 2])
            c[0, 0], c[0, 1], c[0, 2] = cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy
            c[1, 0], c[1, 1], c[1, 2] = cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy
            c[2, 0], c[2, 1], c[2, 2] = -sp, sr * cp, cr * cp
            dr, dp, dy = euler_rate[k, 0], euler_rate[k, 1], euler_rate[k, 2]
            w_nb[0] = dr - dy * sp
            w_nb[1] = dp * cr + dy * sr * cp
            w_nb[2] = -dp * sr + dy * cr * cp
        else:
            c[:, :] = dcm[k]
            w_nb[:] = body_rate[k]
        _sense(c, w_nb, vel[k], acc[k], lla[k, 0], lla[k, 2], w_k, f_k)
        if n_nodes > 0:
            i, wt = k // n_nodes, weights[k]
            for j in range(3):
                w_out[i, j] += wt * w_k[j]
                f_out[i, j] += wt * f_k[j]
        else:
            w_out[k], f_out[k] = w_k, f_k
    return w_out, f_out


def _ned_to_ecef_matrices(lat, lon) -> np.ndarray:
    """(N, 3, 3) matrices taking NED vectors at (lat, lon) into ECEF (transpose of C_en)."""
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    m = np.empty((len(lat), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = -sl * co, -so, -cl * co
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = -sl * so, co, -cl * so
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = cl, 0.0, -sl
    return m


# ----------------------------------------------------------------------------------------------
# Sensor error models
# ----------------------------------------------------------------------------------------------

def bias_series(n: int, dt: float, sigma: float, tau_s: float, rw: float,
                rng: np.random.Generator, initial=None, drift: bool = True) -> np.ndarray:
    """(n, 3) bias process sampled every ``dt`` s, one value per sample interval.

    The initial (turn-on) value is ``initial`` or drawn from N(0, sigma^2) per axis. With
    ``drift`` it then evolves as the first-order Gauss-Markov process of
    :class:`insproc.config.ImuModel` (exact discretization, ``phi = exp(-dt/tau)``, driving
    variance ``sigma^2 (1 - phi^2)``, so it stays stationary with sigma), or, for an infinite
    ``tau_s``, as a random walk of density ``rw`` per sqrt(s).
    """
    b0 = rng.normal(0.0, sigma, 3) if initial is None else np.asarray(initial, dtype=float)
    if not drift or n == 0:
        return np.repeat(b0[None, :], n, axis=0)
    if math.isinf(tau_s):
        phi, q_sd = 1.0, rw * math.sqrt(dt)
    else:
        phi = math.exp(-dt / tau_s)
        q_sd = sigma * math.sqrt(1.0 - phi * phi)
    x = rng.normal(0.0, 1.0, (n, 3)) * q_sd
    x[0] = b0
    return lfilter([1.0], [1.0, -phi], x, axis=0)


def _error_matrix(scale_sigma: float, misalignment_sigma: float, rng: np.random.Generator,
                  scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """Scale factors (3,) and the sensor matrix I + diag(scale) + off-diagonal misalignment."""
    sf = rng.normal(0.0, scale_sigma, 3) if scale else np.zeros(3)
    mis = rng.normal(0.0, misalignment_sigma, (3, 3)) if misalignment_sigma else np.zeros((3, 3))
    np.fill_diagonal(mis, 0.0)
    return sf, np.eye(3) + np.diag(sf) + mis


def _quantize_increments(x: np.ndarray, quantum: float) -> np.ndarray:
    """Quantize increments as an integrating sensor does: the running sum is counted in whole
    quanta, so rounding errors do not accumulate."""
    counts = np.round(np.cumsum(x, axis=0) / quantum)
    return np.diff(counts, axis=0, prepend=0.0) * quantum


def apply_imu_errors(gyro: np.ndarray, accel: np.ndarray, dt: float, model: ImuModel,
                     rng: np.random.Generator, increments: bool = True,
                     bias_drift: bool = True, scale_factors: bool = False,
                     misalignment_sigma: float = 0.0, gyro_bias0=None, accel_bias0=None,
                     gyro_quantum: float | None = None, accel_quantum: float | None = None,
                     ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Measured IMU output from true ``gyro``/``accel`` (N, 3) at uniform interval ``dt``.

    ``measured = M @ true + bias * dt + noise`` for increments (``noise`` sigma ``arw*sqrt(dt)``
    rad and ``vrw*sqrt(dt)`` m/s) and ``M @ true + bias + noise`` for rates (sigma
    ``arw/sqrt(dt)``, ``vrw/sqrt(dt)``), with ``M = I + diag(scale factor) + misalignment``.
    The bias of sample k applies over the interval that ends at it. Quantization (increments
    only) counts whole quanta of the running sum. Returns the measurements and the true errors:
    ``gyro_bias``, ``accel_bias`` (N, 3), ``gyro_scale``, ``accel_scale`` (3,),
    ``gyro_matrix``, ``accel_matrix`` (3, 3).
    """
    n = len(gyro)
    out, truth = [], {}
    for name, data, noise_density, sigma, tau, rw, scale_sigma, b0, quantum in (
            ("gyro", gyro, model.gyro_arw * np.asarray(model.gyro_arw_axis_factors),
             model.gyro_bias_sigma, model.gyro_bias_tau_s,
             model.gyro_bias_rw, model.gyro_scale_sigma, gyro_bias0, gyro_quantum),
            ("accel", accel, model.accel_vrw * np.asarray(model.accel_vrw_axis_factors),
             model.accel_bias_sigma, model.accel_bias_tau_s,
             model.accel_bias_rw, model.accel_scale_sigma, accel_bias0, accel_quantum)):
        bias = bias_series(n, dt, sigma, tau, rw, rng, b0, bias_drift)
        sf, matrix = _error_matrix(scale_sigma, misalignment_sigma, rng, scale_factors)
        noise = rng.normal(0.0, 1.0, (n, 3))
        if scale_factors or misalignment_sigma:
            data = data @ matrix.T
        if increments:
            meas = data + bias * dt + noise * (noise_density * math.sqrt(dt))
            if quantum:
                meas = _quantize_increments(meas, quantum)
        else:
            meas = data + bias + noise * (noise_density / math.sqrt(dt))
        out.append(meas)
        truth.update({f"{name}_bias": bias, f"{name}_scale": sf, f"{name}_matrix": matrix})
    return out[0], out[1], truth


@dataclass
class GnssModel:
    """How the simulated GNSS receiver errs. Sigmas are 1-sigma per NED axis."""

    lever_arm_m: tuple = (0.0, 0.0, 0.0)  #: antenna position in body FRD from the IMU, m
    pos_sigma_m: tuple = (1.5, 1.5, 3.0)  #: white position noise
    vel_sigma_m_s: tuple = (0.15, 0.15, 0.25)  #: white velocity noise
    pos_gm_sigma_m: tuple = (0.0, 0.0, 0.0)  #: first-order Gauss-Markov position error
    pos_gm_tau_s: float = 60.0
    #: sigmas written to the log; default: the true total sigma of the simulated error
    reported_pos_sigma_m: tuple | None = None
    reported_vel_sigma_m_s: tuple | None = None
    time_offset_s: float = 0.0  #: first fix at t_start + offset (fixes need not hit IMU times)
    outages: list = field(default_factory=list)  #: (start_s, duration_s): no fixes inside
    jumps: list = field(default_factory=list)  #: (time_s, (dn, de, dd) m): added to one fix
    num_sats: int = 12


def _offset_lla(lla: np.ndarray, ned: np.ndarray) -> np.ndarray:
    """Geodetic positions moved by small NED offsets (m), to first order in offset/radius."""
    r_m, r_n = radii(lla[:, 0])
    h = lla[:, 2]
    return np.stack([lla[:, 0] + ned[:, 0] / (r_m + h),
                     lla[:, 1] + ned[:, 1] / ((r_n + h) * np.cos(lla[:, 0])),
                     h - ned[:, 2]], axis=1)


def _sample_times(t_start: float, t_end: float, rate_hz: float, first_offset: float) -> np.ndarray:
    n = int(math.floor((t_end - t_start - first_offset) * rate_hz + 1e-9)) + 1
    return t_start + first_offset + np.arange(max(n, 0)) / rate_hz


def simulate_gnss(kin: Kinematics, rate_hz: float, model: GnssModel,
                  rng: np.random.Generator) -> tuple[GnssData, dict]:
    """GNSS fixes of the antenna at ``rate_hz`` with the errors of ``model``.

    Returns the :class:`GnssData` and a dict with the true antenna ``lla``/``vel_ned`` at the
    fix times, the position error process ``pos_error_ned``, and ``jump_indices`` (rows that
    carry an injected jump).
    """
    tr = kin.trajectory
    t = _sample_times(tr.t_start, tr.t_end, rate_hz, model.time_offset_s)
    n = len(t)
    lla_true, vel_true = kin.antenna(t, model.lever_arm_m)
    pos_sigma = np.asarray(model.pos_sigma_m, dtype=float)
    vel_sigma = np.asarray(model.vel_sigma_m_s, dtype=float)
    gm_sigma = np.asarray(model.pos_gm_sigma_m, dtype=float)
    err = rng.normal(0.0, 1.0, (n, 3)) * pos_sigma
    if np.any(gm_sigma):
        phi = math.exp(-1.0 / (rate_hz * model.pos_gm_tau_s))
        drive = rng.normal(0.0, 1.0, (n, 3)) * gm_sigma * math.sqrt(1.0 - phi * phi)
        drive[0] = rng.normal(0.0, 1.0, 3) * gm_sigma
        err += lfilter([1.0], [1.0, -phi], drive, axis=0)
    jump_idx = []
    for when, offset in model.jumps:
        k = int(np.searchsorted(t, when - 1e-9))
        if k < n:
            err[k] += np.asarray(offset, dtype=float)
            jump_idx.append(k)
    vel = vel_true + rng.normal(0.0, 1.0, (n, 3)) * vel_sigma
    lla = _offset_lla(lla_true, err)
    keep = np.ones(n, dtype=bool)
    for start, duration in model.outages:
        keep &= ~((t >= start) & (t < start + duration))
    new_index = np.cumsum(keep) - 1
    rep_pos = np.asarray(model.reported_pos_sigma_m if model.reported_pos_sigma_m is not None
                         else np.hypot(pos_sigma, gm_sigma), dtype=float)
    rep_vel = np.asarray(model.reported_vel_sigma_m_s if model.reported_vel_sigma_m_s
                         is not None else vel_sigma, dtype=float)
    m = int(keep.sum())
    gnss = GnssData(time_s=t[keep], lla=lla[keep], vel_ned=vel[keep],
                    pos_sigma_ned=np.tile(rep_pos, (m, 1)), vel_sigma_ned=np.tile(rep_vel, (m, 1)),
                    fix_type=np.full(m, 3), num_sats=np.full(m, float(model.num_sats)))
    info = {"lla": lla_true[keep], "vel_ned": vel_true[keep], "pos_error_ned": err[keep],
            "jump_indices": np.array([new_index[k] for k in jump_idx if keep[k]], dtype=int)}
    return gnss, info


def simulate_baro(kin: Kinematics, rate_hz: float, rng: np.random.Generator,
                  sigma_m: float = 0.5, bias_m: float = 0.0, scale: float = 0.0) -> BaroData:
    """Barometric altitude: true ellipsoidal height ``h`` + constant ``bias_m`` + ``scale``
    times the height change since the start ``h - h(t_start)`` + white noise."""
    tr = kin.trajectory
    t = _sample_times(tr.t_start, tr.t_end, rate_hz, 0.0)
    h = kin.lla(t)[:, 2]
    alt = h + bias_m + rng.normal(0.0, sigma_m, len(t))
    if scale:
        alt += scale * (h - kin.lla(np.array([tr.t_start]))[0, 2])
    return BaroData(t, alt)


def simulate_mag(kin: Kinematics, rate_hz: float, rng: np.random.Generator,
                 field_ned_t=DEFAULT_MAG_NED_T, sigma_t: float = 0.3e-6, hard_iron_t=None,
                 soft_iron=None) -> MagData:
    """Magnetometer: a constant NED field (tesla) rotated into the body frame, distorted by
    the vehicle's iron when given (``soft_iron`` 3x3 times the field, plus ``hard_iron_t``
    body, tesla; the log then says the offsets are not applied), plus noise."""
    tr = kin.trajectory
    t = _sample_times(tr.t_start, tr.t_end, rate_hz, 0.0)
    c = tr.attitude(t)[0]
    field_b = np.einsum("nji,j->ni", c, np.asarray(field_ned_t, dtype=float))
    if soft_iron is not None:
        field_b = field_b @ np.asarray(soft_iron, float).T
    if hard_iron_t is not None:
        field_b = field_b + np.asarray(hard_iron_t, float)
    return MagData(t, field_b + rng.normal(0.0, sigma_t, field_b.shape),
                   calibrated=hard_iron_t is None and soft_iron is None)


def simulate(trajectory: TrajectoryModel, imu_model: ImuModel | None = None,
             imu_rate_hz: float = 200.0, gnss_rate_hz: float | None = 10.0,
             seed: int | np.random.Generator | None = 0, increments: bool = True,
             gnss: GnssModel | None = None, bias_drift: bool = True,
             scale_factors: bool = False, misalignment_sigma: float = 0.0,
             gyro_bias0=None, accel_bias0=None, gyro_quantum: float | None = None,
             accel_quantum: float | None = None, baro_rate_hz: float | None = None,
             baro_sigma_m: float = 0.5, baro_bias_m: float = 0.0, baro_scale: float = 0.0,
             mag_rate_hz: float | None = None, n_nodes: int = 4,
             vibration: Vibration | None = None) -> Log:
    """Simulate a complete log of ``trajectory``.

    IMU samples at ``t_start + k / imu_rate_hz`` (k = 1, 2, ...), each the increment over the
    interval ending at it (or, with ``increments=False``, the rates at that instant), with the
    errors of ``imu_model`` (``None``: a perfect IMU). GNSS fixes at ``gnss_rate_hz`` with the
    errors of ``gnss`` (``None`` rate: no GNSS). Optional baro (``baro_scale``: its altitude
    changes are ``1 + baro_scale`` times the true ones) and magnetometer streams.
    ``vibration`` adds a :class:`Vibration` to the IMU outputs (not to the truth).

    ``Log.truth`` holds the true trajectory at the IMU times; ``Log.metadata`` holds
    ``true_gyro_bias`` (rad/s) and ``true_accel_bias`` (m/s^2) as (N, 3) arrays aligned with
    the IMU samples, the scale factors and sensor matrices, the GNSS lever arm and injected jump
    rows, and ``simulation`` (a description of the run).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    imu_rng, gnss_rng, baro_rng, mag_rng, vib_rng = rng.spawn(5)
    kin = Kinematics(trajectory)
    dt = 1.0 / imu_rate_hz
    n = int(math.floor((trajectory.t_end - trajectory.t_start) * imu_rate_hz + 1e-9))
    t_imu = trajectory.t_start + np.arange(1, n + 1) * dt
    if increments:
        gyro, accel = kin.imu_increments(np.concatenate([[trajectory.t_start], t_imu]), n_nodes)
    else:
        gyro, accel = kin.imu_rates(t_imu)
    if vibration is not None:
        edges = np.concatenate([[trajectory.t_start], t_imu])
        vg, va = vibration_outputs(edges, vibration, vib_rng, increments)
        gyro, accel = gyro + vg, accel + va
    meta: dict = {}
    if imu_model is not None:
        gyro, accel, err = apply_imu_errors(
            gyro, accel, dt, imu_model, imu_rng, increments, bias_drift, scale_factors,
            misalignment_sigma, gyro_bias0, accel_bias0, gyro_quantum, accel_quantum)
        meta.update({f"true_{k}": v for k, v in err.items()})
    else:
        meta.update({"true_gyro_bias": np.zeros((n, 3)), "true_accel_bias": np.zeros((n, 3))})
    log = Log(source=f"simulated:{trajectory.name}", format="simulated")
    log.imu = ImuData(t_imu, gyro, accel, increments=increments)
    log.truth = kin.truth(t_imu)
    if gnss_rate_hz:
        gnss = gnss or GnssModel()
        log.gnss, info = simulate_gnss(kin, gnss_rate_hz, gnss, gnss_rng)
        meta["gnss_lever_arm_m"] = np.asarray(gnss.lever_arm_m, dtype=float)
        meta["gnss_jump_indices"] = info["jump_indices"]
        meta["gnss_true_lla"] = info["lla"]
        meta["gnss_true_vel_ned"] = info["vel_ned"]
    if baro_rate_hz:
        log.baro = simulate_baro(kin, baro_rate_hz, baro_rng, baro_sigma_m, baro_bias_m,
                                 baro_scale)
    if mag_rate_hz:
        log.mag = simulate_mag(kin, mag_rate_hz, mag_rng)
    meta["simulation"] = {
        "scenario": trajectory.name, "duration_s": trajectory.t_end - trajectory.t_start,
        "start_lla": [float(x) for x in trajectory.lla0], "imu_rate_hz": imu_rate_hz,
        "increments": increments, "seed": seed if isinstance(seed, int) else None,
        "imu_model": None if imu_model is None else dataclasses.asdict(imu_model),
        "bias_drift": bias_drift, "scale_factors": scale_factors,
        "misalignment_sigma": misalignment_sigma, "gnss_rate_hz": gnss_rate_hz,
        "gnss_model": dataclasses.asdict(gnss) if gnss_rate_hz else None,
        "vibration": None if vibration is None else dataclasses.asdict(vibration),
    }
    log.metadata.update(meta)
    log.assumptions.append("simulated log: exact truth, conventions body FRD / NED / WGS84")
    return log
