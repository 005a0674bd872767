"""Forward closed-loop error-state EKF (loosely coupled).

The filter steps through *epochs*: IMU sample indices at which something happens (a measurement,
an output time). Between epochs the compiled kernel :func:`.error_model.propagate` mechanizes
every IMU sample and propagates the covariance; at an epoch each measurement is gated by its
normalized innovation squared against the chi-square quantile and, if accepted, applied with a
Joseph-form update; the accumulated error estimate is then fed back into the nominal state and
the error state reset to zero.

What the RTS smoother needs (prior and posterior covariance, transition, correction and nominal
state at every epoch) is kept in an :class:`EpochStore`, in memory or, for long logs, in numpy
memmaps on disk.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import weakref
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..errors import FilterDivergedError
from ..nav.earth import OMEGA_IE, gravity
from ..nav.strapdown import NAV_SIZE, make_nav_state
from ..solution import InnovationRecord
from .aiding_residuals import ZUPT as ZUPT_CODE
from .error_model import FORCE_SMOOTHING_S, StateLayout, corrected_rate, feedback, propagate
from .kalman import chi2_gate
from .kalman import update as kalman_update
from .measurements import (
    N_PARAMS,
    N_STATE_REFS,
    Measurement,
    check_registered,
    decay_receiver_error,
    residual_kernel,
)
from .policies import FilterPolicies
from .rest_updates import (
    add_rest_noise,
    rejected_run_start,
    rest_noise_schedule,
    widen_for_rest,
)
from .spill import release_pages
from .state_index import (
    CORR_BA,
    CORR_BG,
    ERR_POS,
    ERR_VEL,
    IMU_CORR_SIZE,
    MOTION_ACCEL,
    MOTION_RATE,
    MOTION_SIZE,
    NAV_H,
    NAV_LAT,
    NOISE_BA_INV_TAU,
    NOISE_BG_INV_TAU,
)

#: above this many bytes the epoch store goes to disk (about 1.2 h of a 400 Hz log with 10 Hz
#: GNSS and output); its pages are handed back as the passes go (:func:`release_pages`), so a
#: long log's store costs disk and page cache, not the process's memory
MEMMAP_THRESHOLD_BYTES = 2**29
#: a measurement accepted this recently vouches for the state (see _reacquire_wait), s
VOUCH_RECENT_S = 1.0
#: ... for rejections that began within this long of the last accepted update, s
VOUCH_TRACKING_GAP_S = 2.0
#: a ZUPT accepted this recently says the vehicle is at rest (the force impulse's condition,
#: see _forward_epochs), s
REST_RECENT_S = 1.0
#: the largest factor by which a re-run raises the process noise (see reacquisition_boosts)
MAX_NOISE_BOOST = 1e6


@dataclass
class InitialState:
    """Where the filter starts: nominal state and its uncertainty at ``time_s``."""

    time_s: float
    lla: np.ndarray  #: lat rad, lon rad, h m
    vel_ned: np.ndarray
    quat: np.ndarray  #: scalar-first, body to NED
    P0: np.ndarray  #: initial error covariance (layout.size square)
    imu_corr: np.ndarray = field(default_factory=lambda: np.zeros(IMU_CORR_SIZE))
    aux: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the vehicle stands still at ``time_s`` (aligned at rest): the dynamics matrix starts
    #: from the specific force of rest, gravity alone, not from the first raw sample's
    at_rest: bool = False


class EpochRows:
    """Rows ``index`` of one epoch-store array, read a block at a time by slicing (``rows[a:b]``
    is an array): what :func:`.output.solution_from_states` needs of the covariances without a
    copy of every epoch's matrix. Valid while the store is open."""

    def __init__(self, array: np.ndarray, index: np.ndarray):
        self.array, self.index = array, index

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, rows: slice) -> np.ndarray:
        block = np.asarray(self.array[self.index[rows]])
        release_pages(self.array)
        return block


class EpochStore:
    """Per-epoch arrays for the smoother; memmapped in a temporary folder when large.

    A context manager: ``with EpochStore(...) as st:`` removes the folder however the block
    ends. Whoever holds a store closes it (:meth:`close`, idempotent); a store that is dropped
    unclosed, or still open when the interpreter exits (Ctrl-C), is removed by a finalizer, so
    no run leaves its memmaps in the temp folder.
    """

    ARRAYS = ("p_prior", "p_post", "phi", "dx", "nav", "corr", "aux")

    def __init__(self, n_epochs: int, n_states: int, n_aux: int, in_memory: bool | None = None):
        per_epoch = 8 * (3 * n_states * n_states + n_states + NAV_SIZE + IMU_CORR_SIZE + n_aux)
        total = per_epoch * n_epochs
        self.on_disk = (total > MEMMAP_THRESHOLD_BYTES) if in_memory is None else not in_memory
        self.nbytes = total
        self._tmpdir = tempfile.mkdtemp(prefix="insproc-") if self.on_disk else None
        self._finalizer = (weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
                           if self.on_disk else None)
        shapes = {"p_prior": (n_epochs, n_states, n_states),
                  "p_post": (n_epochs, n_states, n_states),
                  "phi": (n_epochs, n_states, n_states), "dx": (n_epochs, n_states),
                  "nav": (n_epochs, NAV_SIZE), "corr": (n_epochs, IMU_CORR_SIZE),
                  "aux": (n_epochs, n_aux)}
        try:
            for name in self.ARRAYS:
                if self.on_disk:
                    arr = np.lib.format.open_memmap(os.path.join(self._tmpdir, name + ".npy"),
                                                    mode="w+", dtype=np.float64,
                                                    shape=shapes[name])
                else:
                    arr = np.empty(shapes[name])
                setattr(self, name, arr)
        except BaseException:  # a full disk, Ctrl-C: no half-made folder stays behind
            self.close()
            raise

    @property
    def closed(self) -> bool:
        return getattr(self, "p_post", None) is None

    def release(self) -> None:
        """Hand the pages of an on-disk store back (see :func:`release_pages`)."""
        if self.on_disk and not self.closed:
            release_pages(*(getattr(self, name) for name in self.ARRAYS))

    def close(self) -> None:
        """Release the arrays and remove the disk files (safe to call more than once)."""
        for name in self.ARRAYS:
            setattr(self, name, None)
        if self._tmpdir is not None:
            # memmaps must be unreferenced before the files go (Windows); rmtree is the
            # finalizer's, so calling it here also disarms it
            self._finalizer()
            self._tmpdir = None

    def __enter__(self) -> EpochStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class ForwardRun:
    """Everything the forward pass produced."""

    epoch_time_s: np.ndarray
    epoch_index: np.ndarray  #: IMU sample index of each epoch
    is_output: np.ndarray  #: epochs that are output epochs
    store: EpochStore
    layout: StateLayout
    innovations: dict[str, InnovationRecord]
    stats: dict

    def close(self) -> None:
        """Release the epoch store (see :class:`EpochStore`)."""
        self.store.close()

    def __enter__(self) -> ForwardRun:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_epochs(t_imu: np.ndarray, i_start: int, measurements: list[Measurement],
                 output_times: np.ndarray):
    """Epoch sample indices, output flags, and for each measurement the epoch of each sample.

    A measurement is attached to the IMU sample nearest its time; samples outside the IMU span
    processed by the filter get epoch -1 (not used, counted).
    """
    t_first, t_last = t_imu[i_start], t_imu[-1]

    def nearest(times):
        idx = np.clip(np.searchsorted(t_imu, times), 1, len(t_imu) - 1)
        left_closer = (times - t_imu[idx - 1]) < (t_imu[idx] - times)
        idx = idx - left_closer
        inside = (times >= t_first) & (times <= t_last)
        return np.where(inside, np.maximum(idx, i_start), -1)

    meas_idx = [nearest(m.time_s) for m in measurements]
    out_idx = nearest(output_times)
    out_idx = out_idx[out_idx >= 0]
    all_idx = np.concatenate([[i_start, len(t_imu) - 1], out_idx, *[i[i >= 0] for i in meas_idx]])
    epochs = np.unique(all_idx)
    is_output = np.isin(epochs, out_idx)
    meas_epoch = [np.where(i >= 0, np.searchsorted(epochs, i), -1) for i in meas_idx]
    return epochs, is_output, meas_epoch


#: the IMU increments (each ending at ``t``), body FRD: ``dt`` s, ``dtheta`` rad, ``dvel`` m/s
ImuArrays = namedtuple("ImuArrays", ["t", "dt", "dtheta", "dvel"])
#: the epochs (IMU sample index of each), the measurement rows processed at each epoch
#: (``rows[starts[k]:starts[k + 1]]``), the process-noise factor up to each epoch and the
#: velocity process noise added at rest up to each epoch (body-axis PSD, see rest_updates)
Schedule = namedtuple("Schedule", ["epochs", "starts", "rows", "q_scale", "rest_psd"])
#: every measurement sample of the run, one row each: its source (index into the sources),
#: time (s), value and 1-sigma padded to 3, dimension
MeasurementTable = namedtuple("MeasurementTable", ["source", "t", "val", "sig", "dim"])
#: per measurement source (instance): type code, constants, state references, chi-square gate,
#: re-acquisition wait (s, 0: never), first position state it measures, the source that vouches
#: for it (-1: none) and the longer wait while it does (see _reacquire_wait)
Sources = namedtuple("Sources", ["code", "params", "states", "gate", "reacquire",
                                 "reacq_state", "vouch", "vouch_wait"])
#: the filter state, updated in place: nominal navigation state, IMU corrections, aux states,
#: covariance, the low-passed specific force (see error_model.propagate), and per source the
#: time of its last accepted update and how long before its current run of rejections began
FilterState = namedtuple("FilterState", ["nav", "corr", "aux", "P", "f_smooth", "last_ok",
                                         "run_gap"])
#: the run's constants: process-noise vector, covariance sub-step (s), IMU gap bridging
#: ``[threshold s, accel sigma, rate sigma]``, KernelLayout, Earth rate (rad/s), and the
#: heuristics switched on (policies.KernelPolicies)
RunSettings = namedtuple("RunSettings", ["noise", "max_step", "gap", "lay", "earth_rate",
                                         "policy"])
#: the arrays of an EpochStore, one row per epoch
StoreArrays = namedtuple("StoreArrays", ["phi", "p_prior", "p_post", "dx", "nav", "corr",
                                         "aux"])
#: per measurement row: innovation (measured minus predicted), its covariance, NIS, accepted,
#: re-acquired
Records = namedtuple("Records", ["nu", "s", "nis", "ok", "reset"])


@njit(cache=True)
def _reacquire_wait(c, t, src, state):
    """How long rejections of source ``c`` must last before it re-acquires:
    ``src.reacquire[c]``, or the longer ``src.vouch_wait[c]`` while the source ``src.vouch[c]``
    (GNSS velocity for GNSS position) has been accepted within the last VOUCH_RECENT_S, if the
    run of rejections began while ``c`` was being accepted (``state.run_gap[c]``, the time from
    its last acceptance to the run's first rejection, at most VOUCH_TRACKING_GAP_S): then the
    INS demonstrably tracks the motion, and a position disagreement that appears out of a
    tracking state is far more likely the receiver's (multipath, a bad solution) than the
    state's. After a GNSS outage the INS has drifted while velocity recovers first: no
    vouching there."""
    v = src.vouch[c]
    if (v >= 0 and t - state.last_ok[v] <= VOUCH_RECENT_S
            and state.run_gap[c] <= VOUCH_TRACKING_GAP_S):
        return src.vouch_wait[c]
    return src.reacquire[c]


@njit(cache=True)
def _zupt_accepted_recently(t, src, last_ok):
    """Whether a ZUPT was accepted within REST_RECENT_S of ``t`` (``last_ok``: the time of
    each source's last accepted update); ``zupt_accepted_now`` in :func:`_forward_epochs` is
    the narrower test, a ZUPT accepted at this epoch."""
    for c in range(len(src.code)):
        if src.code[c] == ZUPT_CODE and t - last_ok[c] <= REST_RECENT_S:
            return True
    return False


@njit(cache=True)
def decay_imu_bias(corr, noise, interval):
    """Propagate the IMU bias corrections (``corr``, m/s^2 and rad/s) over ``interval`` s as
    the error model's first-order Gauss-Markov biases: their mean decays as
    ``exp(-|interval| / tau)`` (1/tau from the process-noise vector; 0 for a random walk), so
    that the error state's dynamics (``F = -1/tau``) hold for the estimate too."""
    fa = np.exp(-abs(interval) * noise[NOISE_BA_INV_TAU])
    fg = np.exp(-abs(interval) * noise[NOISE_BG_INV_TAU])
    for j in range(3):
        corr[CORR_BA + j] *= fa
        corr[CORR_BG + j] *= fg


@njit(cache=True)
def _forward_epochs(k0, k1, imu, sched, meas, src, state, cfg, store, rec):
    """Epochs ``k0 .. k1-1`` of the forward filter; ``state``, ``store`` and ``rec`` are
    updated in place (the bundles are the namedtuples above).

    Returns -1 on success, or the epoch at which the covariance stopped being positive definite
    (or the state became non-finite).

    Re-acquisition: a source with ``src.reacquire[c] > 0`` (GNSS position, baro) that has been
    rejected for longer than that many seconds (see :func:`_reacquire_wait`) means the state
    has left the truth behind (after an IMU gap, a bad alignment, a long outage); the
    covariance of the position states it measures (from ``src.reacq_state[c]``) is then
    widened to the size of the residual, and that of their velocities to the residual over the
    elapsed time, and the update is tried again, so the filter recovers instead of rejecting
    forever. ``state.last_ok[c]`` holds the time of the last accepted update of each source and
    ``state.run_gap[c]`` how long before the current run of rejections began (both updated
    here). ``sched.q_scale[k]`` multiplies the INS process noise up to epoch ``k``.
    """
    nav, corr, aux, P, f_smooth = state.nav, state.corr, state.aux, state.P, state.f_smooth
    last_ok, run_gap = state.last_ok, state.run_gap
    epochs = sched.epochs
    n = P.shape[0]
    phi = np.eye(n)
    dx = np.zeros(n)
    # corrected body rate of the epoch's IMU interval (rad/s, body) and NED acceleration
    # (m/s^2, vibration filtered out), for the measurement kernels
    motion = np.zeros(MOTION_SIZE)
    for k in range(k0, k1):
        i_e = epochs[k]
        if k > 0:
            propagate(nav, corr, imu.dtheta, imu.dvel, imu.dt, epochs[k - 1] + 1, i_e + 1, P,
                      phi, cfg.noise, cfg.max_step, cfg.lay, cfg.gap, f_smooth, cfg.earth_rate,
                      sched.q_scale[k], cfg.policy.shrink_horizontal_force)
            if sched.rest_psd[k, 0] + sched.rest_psd[k, 1] + sched.rest_psd[k, 2] > 0.0:
                add_rest_noise(P, sched.rest_psd[k], imu.t[i_e] - imu.t[epochs[k - 1]], nav)
            decay_receiver_error(aux, src.code, src.states, cfg.noise, cfg.lay,
                                 imu.t[i_e] - imu.t[epochs[k - 1]])
            if cfg.policy.bias_decay:
                decay_imu_bias(corr, cfg.noise, imu.t[i_e] - imu.t[epochs[k - 1]])
            for j in range(3):
                motion[MOTION_RATE + j] = corrected_rate(imu.dtheta[i_e], imu.dt[i_e], corr, j)
            # the NED acceleration: the low-passed specific force of the corrected trajectory
            # (see propagate) plus gravity
            if not np.isnan(f_smooth[0]):
                for j in range(3):
                    motion[MOTION_ACCEL + j] = f_smooth[j]
                motion[MOTION_ACCEL + 2] += gravity(nav[NAV_LAT], nav[NAV_H])
        else:
            phi[:, :] = np.eye(n)
        store.phi[k] = phi
        store.p_prior[k] = P
        dx[:] = 0.0
        zupt_accepted_now = False
        for p in range(sched.starts[k], sched.starts[k + 1]):
            r = sched.rows[p]
            c = meas.source[r]
            d = meas.dim[r]
            t_m = meas.t[r]
            y, H, R = residual_kernel(src.code[c], meas.val[r], meas.sig[r], t_m - imu.t[i_e],
                                      src.params[c], src.states[c], nav, motion, corr, aux,
                                      cfg.lay, cfg.earth_rate)
            nis, ok, z, S = kalman_update(P, dx, y, H, R, src.gate[c])
            if not np.isfinite(nis):
                return k
            if ok:
                last_ok[c] = t_m
                run_gap[c] = np.nan
            elif np.isnan(run_gap[c]):
                run_gap[c] = t_m - last_ok[c]
            if (not ok and cfg.policy.reacquire_widening and src.reacquire[c] > 0.0
                    and src.code[c] != ZUPT_CODE
                    and t_m - last_ok[c] > _reacquire_wait(c, t_m, src, state)):
                elapsed = t_m - last_ok[c]
                for a in range(d):
                    # the widening is extra process noise at this epoch: the smoother must see
                    # it in the prior covariance too
                    grow_p, grow_v = z[a] * z[a], (z[a] / elapsed) ** 2
                    i_p = src.reacq_state[c] + a
                    i_v = i_p - ERR_POS + ERR_VEL
                    P[i_p, i_p] += grow_p
                    P[i_v, i_v] += grow_v
                    store.p_prior[k, i_p, i_p] += grow_p
                    store.p_prior[k, i_v, i_v] += grow_v
                nis, ok, z, S = kalman_update(P, dx, y, H, R, src.gate[c])
                last_ok[c] = t_m
                run_gap[c] = np.nan
                rec.reset[r] = True
            elif (not ok and cfg.policy.reacquire_widening and src.code[c] == ZUPT_CODE
                    and src.reacquire[c] > 0.0):
                # rest that the INS does not see (see rest_updates): widen and try again
                q = rejected_run_start(r, meas.source, meas.t, rec.ok)
                if q < r and t_m - meas.t[q] >= src.reacquire[c] - 1e-9:
                    widen_for_rest(P, store.p_prior[k], z, -rec.nu[q, :3], t_m - meas.t[q], nav)
                    nis, ok, z, S = kalman_update(P, dx, y, H, R, src.gate[c])
                    if ok:
                        last_ok[c] = t_m
                        run_gap[c] = np.nan
                    rec.reset[r] = True
            for a in range(d):
                rec.nu[r, a] = -z[a]
                for b in range(d):
                    rec.s[r, a, b] = S[a, b]
            rec.nis[r] = nis
            rec.ok[r] = ok
            zupt_accepted_now |= ok and src.code[c] == ZUPT_CODE
        if sched.starts[k + 1] > sched.starts[k]:
            feedback(nav, corr, aux, dx, cfg.lay)
            if (cfg.policy.force_impulse and not np.isnan(f_smooth[0])
                    and _zupt_accepted_recently(imu.t[i_e], src, last_ok)):
                # at rest the low-passed specific force follows the corrected velocity: a
                # correction is a velocity step, i.e. an impulse into the filter (see
                # propagate). Only at rest, where the ZUPT pins the corrected trajectory to
                # the truth: in motion the corrections carry the receiver's noise, and as
                # impulses they are accelerations that did not happen, from which the filter
                # would learn a heading (see policies.py)
                for j in range(3):
                    f_smooth[j] -= dx[ERR_VEL + j] / FORCE_SMOOTHING_S
            if zupt_accepted_now and not np.isnan(f_smooth[0]):
                # at rest the corrected trajectory does not accelerate: what the low-passed
                # force shows horizontally is bias and tilt error, which the dynamics matrix
                # would turn into heading information (heading x horizontal force)
                f_smooth[0] = 0.0
                f_smooth[1] = 0.0
            for i in range(n):
                if not (P[i, i] > 0.0):
                    return k
            for i in range(nav.shape[0]):
                if not np.isfinite(nav[i]):
                    return k
        store.dx[k] = dx
        store.p_post[k] = P
        store.nav[k] = nav
        store.corr[k] = corr
        store.aux[k] = aux
    return -1


def _reset_event(m: Measurement, r: int, ok, attempted, residual, epoch: int, t_start: float):
    """One re-acquisition of measurement ``m`` at its sample ``r``: when, how long after the
    last accepted update, whether the rejections began out of tracking (within
    VOUCH_TRACKING_GAP_S of that update) or after a gap (an outage), and the residual."""
    t = m.time_s
    before = np.flatnonzero(ok[:r])
    t_ok = float(t[before[-1]]) if len(before) else float(t_start)
    tried = np.flatnonzero(attempted[:r] & ~ok[:r] & (t[:r] > t_ok))
    first_rejected = float(t[tried[0]]) if len(tried) else float(t[r])
    return {"measurement": m.name, "time_s": float(t[r]), "epoch": int(epoch),
            "last_accepted_s": t_ok, "after_gap": bool(first_rejected - t_ok
                                                       > VOUCH_TRACKING_GAP_S),
            "residual": float(np.linalg.norm(residual)), "position_state": int(m.reacquire_state),
            "dim": int(m.dim), "widened": "velocity" if m.code == ZUPT_CODE else "position"}


def _vouched(run: ForwardRun, ev: dict) -> bool:
    """Whether GNSS velocity was passing the gate when ``ev`` re-acquired GNSS position (the
    INS was tracking: the receiver jumped), as in :func:`_reacquire_wait`."""
    if ev["measurement"] != "gnss_pos" or "gnss_vel" not in run.innovations:
        return False
    vel = run.innovations["gnss_vel"]
    ok_t = vel.time_s[np.asarray(vel.accepted, bool)]
    return bool(np.any((ok_t <= ev["time_s"]) & (ok_t >= ev["time_s"] - VOUCH_RECENT_S)))


def reacquisition_boosts(run: ForwardRun) -> list:
    """Process-noise boosts that would have kept the forward covariance honest across each
    re-acquisition that followed a gap (an outage) or a divergence of the INS (GNSS velocity
    rejected too): ``(t0, t1, factor)`` with ``t0`` the last accepted update, ``t1`` the
    re-acquisition and ``factor`` the ratio of the residual's square to the position variance
    the filter added over the interval.

    Re-acquisition widens the covariance at one epoch, which the smoother reads as a jump of
    the state there: it cannot then pull the drifted outage towards the fixes after it. Run
    again with these boosts, the drift is spread over the outage, where it happened. Rejection
    runs that began out of tracking while GNSS velocity still passed (a receiver jump,
    multipath) are left alone.
    """
    st = run.store
    t_ep = run.epoch_time_s
    out = []
    for ev in run.stats["reacquisitions"]:
        if ev.get("widened") == "velocity":  # a ZUPT's: the rest, not an outage's drift
            continue
        if not ev["after_gap"] and _vouched(run, ev):
            continue
        k1 = ev["epoch"] - 1
        k0 = int(np.searchsorted(t_ep, ev["last_accepted_s"]))
        if k1 <= k0:
            continue
        idx = slice(ev["position_state"], ev["position_state"] + ev["dim"])
        grown = float(np.trace(st.p_post[k1][idx, idx]) - np.trace(st.p_post[k0][idx, idx]))
        factor = float(np.clip(ev["residual"] ** 2 / max(grown, 1e-9), 1.0, MAX_NOISE_BOOST))
        if factor > 1.0:
            out.append((float(t_ep[k0]), float(ev["time_s"]), factor))
    return out


def _sources(measurements: list[Measurement], gate_probability: float, reacquire_s: float,
             reacquire_vouched_s: float, vouching: bool = True) -> Sources:
    """The per-source table of the kernel: each measurement instance's code, constants, state
    references and gate (its own ``gate_probability``, else the run's); its re-acquisition
    settings, and the source named by its ``vouched_by`` (none when not ``vouching``)."""
    check_registered(measurements)
    n = len(measurements)
    src = Sources(code=np.array([m.code for m in measurements], np.int64),
                  params=np.zeros((n, N_PARAMS)), states=np.full((n, N_STATE_REFS), -1, np.int64),
                  gate=np.zeros(n), reacquire=np.zeros(n), reacq_state=np.zeros(n, np.int64),
                  vouch=np.full(n, -1, np.int64), vouch_wait=np.zeros(n))
    names = [m.name for m in measurements]
    for i, m in enumerate(measurements):
        src.params[i] = m.params
        src.states[i] = m.states
        prob = gate_probability if m.gate_probability is None else m.gate_probability
        src.gate[i] = chi2_gate(prob, m.dim)
        src.reacquire[i] = reacquire_s if m.reacquire else m.rest_reacquire_s
        src.reacq_state[i] = m.reacquire_state
        if vouching and m.reacquire and m.vouched_by in names:
            src.vouch[i] = names.index(m.vouched_by)
            src.vouch_wait[i] = reacquire_vouched_s
    return src


def run_forward(t_imu, dt, dtheta, dvel, init: InitialState, measurements: list[Measurement],
                layout: StateLayout, noise: np.ndarray, output_times: np.ndarray,
                gate_probability: float = 0.9999, max_step: float = 0.05,
                reacquire_s: float = 5.0, reacquire_vouched_s: float = 30.0,
                gap=(np.inf, 0.0, 0.0),
                progress=None, in_memory: bool | None = None,
                noise_boosts=(), earth_rate: float = OMEGA_IE,
                policies: FilterPolicies | None = None) -> ForwardRun:
    """Run the forward filter from ``init`` to the end of the IMU data.

    ``t_imu``, ``dt``, ``dtheta``, ``dvel``: IMU increments (each ending at ``t_imu``), body FRD.
    ``reacquire_s``: after this long with every update of a re-acquiring measurement (GNSS
    position) rejected, its covariance is widened and the update retried (see
    :func:`_forward_epochs`); ``reacquire_vouched_s`` replaces it while the measurement
    named by its ``vouched_by`` (GNSS velocity) keeps being accepted. ``gap``: (threshold s,
    accel sigma m/s^2, rate sigma rad/s) for IMU gaps (see :func:`.error_model.propagate`).
    ``noise_boosts``: ``(t0, t1, factor)`` intervals over which the process noise is
    multiplied by ``factor`` (see :func:`reacquisition_boosts`).
    ``progress``: optional callable taking the fraction done, called now and then.
    The returned run owns its epoch store: close it (``run.close()``, or ``with run_forward(...)
    as run:``). When the run fails (divergence, an exception in ``progress``, Ctrl-C) the store
    is closed before the exception leaves, so nothing stays in the temp folder.
    ``earth_rate``: Earth's rotation rate (rad/s) for the mechanization, the error dynamics and
    every measurement that sees it (GNSS velocity, ZARU, NHC, odometer). A time-reversed pass
    (increments in reverse order, gyro increments and velocity negated, accelerometer
    increments as they are) is a forward pass in a world spinning the other way:
    ``earth_rate=-OMEGA_IE``.
    ``policies``: the heuristics to use (:class:`.policies.FilterPolicies`; default all on).
    """
    wall0 = time.perf_counter()
    i_start = int(np.searchsorted(t_imu, init.time_s))
    if i_start >= len(t_imu) - 1:
        raise FilterDivergedError(f"filter start time {init.time_s:.2f} s is after the IMU data")
    epochs, is_output, meas_epoch = build_epochs(t_imu, i_start, measurements, output_times)
    n_ep, n = len(epochs), layout.size
    store = EpochStore(n_ep, n, len(layout.aux), in_memory)
    try:
        # Flatten every measurement sample into one table; the schedule lists its rows per epoch.
        sizes = [len(m) for m in measurements]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        total = int(offsets[-1])
        meas = MeasurementTable(
            source=np.repeat(np.arange(len(measurements), dtype=np.int64),
                             np.asarray(sizes, np.int64)),
            t=np.concatenate([m.time_s for m in measurements]) if total else np.zeros(0),
            val=np.zeros((total, 3)), sig=np.ones((total, 3)),
            dim=np.repeat(np.array([m.dim for m in measurements], np.int64),
                          np.asarray(sizes, np.int64)))
        for m, o in zip(measurements, offsets):
            meas.val[o:o + len(m), :m.values.shape[1]] = m.values
            meas.sig[o:o + len(m), :m.dim] = m.sigma
        policies = FilterPolicies() if policies is None else policies
        src = _sources(measurements, gate_probability, reacquire_s, reacquire_vouched_s,
                       policies.vouching)
        ep_by_row = np.concatenate(meas_epoch) if total else np.zeros(0, np.int64)
        valid = np.flatnonzero(ep_by_row >= 0)
        rows = valid[np.argsort(ep_by_row[valid], kind="stable")]
        q_scale = np.ones(n_ep)
        t_ep = t_imu[epochs]
        for t0, t1, factor in noise_boosts:
            q_scale[(t_ep > t0) & (t_ep <= t1)] *= factor
        sched = Schedule(epochs.astype(np.int64), np.searchsorted(
            ep_by_row[rows], np.arange(n_ep + 1)).astype(np.int64), rows.astype(np.int64),
            q_scale, rest_noise_schedule(measurements, t_ep))
        rec = Records(nu=np.full((total, 3), np.nan), s=np.full((total, 3, 3), np.nan),
                      nis=np.full(total, np.nan), ok=np.zeros(total, np.bool_),
                      reset=np.zeros(total, np.bool_))
        state = FilterState(
            nav=make_nav_state(init.lla, init.vel_ned, init.quat),
            corr=init.imu_corr.astype(float).copy(), aux=init.aux.astype(float).copy(),
            P=init.P0.astype(float).copy(),
            # specific force for the dynamics matrix (propagate)
            f_smooth=(np.array([0.0, 0.0, -gravity(init.lla[0], init.lla[2])]) if init.at_rest
                      else np.full(3, np.nan)),
            last_ok=np.full(len(measurements), float(init.time_s)),
            run_gap=np.full(len(measurements), np.nan))  # see _reacquire_wait
        cfg = RunSettings(np.asarray(noise, dtype=float), float(max_step),
                          np.asarray(gap, dtype=float), layout.kernel(), float(earth_rate),
                          policies.kernel())
        imu = ImuArrays(t_imu, dt, dtheta, dvel)
        arrays = StoreArrays(*(np.asarray(getattr(store, name)) for name in StoreArrays._fields))
        chunk = max(1, n_ep // 50)
        for k0 in range(0, n_ep, chunk):
            k1 = min(n_ep, k0 + chunk)
            bad = _forward_epochs(k0, k1, imu, sched, meas, src, state, cfg, arrays, rec)
            store.release()
            release_pages(dt, dtheta, dvel)
            if bad >= 0:
                raise FilterDivergedError(
                    f"covariance stopped being positive definite at t={t_imu[epochs[bad]]:.3f} s "
                    "(filter diverged); check the IMU units/preset and the GNSS sigmas")
            if progress is not None:
                progress(k1 / n_ep)
        try:
            np.linalg.cholesky(state.P)
        except np.linalg.LinAlgError:
            raise FilterDivergedError("final covariance is not positive definite; the filter "
                                      "diverged (check IMU units, preset and GNSS sigmas)") from None

        innovations, updates, resets = {}, {}, []
        for m, o in zip(measurements, offsets):
            sl = slice(o, o + len(m))
            attempted = ep_by_row[sl] >= 0
            ok = rec.ok[sl]
            for r in np.flatnonzero(rec.reset[sl]):
                resets.append(_reset_event(m, r, ok, attempted, rec.nu[o + r, :m.dim],
                                           ep_by_row[o + r], init.time_s))
            innovations[m.name] = InnovationRecord(
                name=m.name, components=list(m.components), unit=m.unit,
                time_s=m.time_s[attempted], innovation=rec.nu[sl][attempted, :m.dim],
                innovation_cov=rec.s[sl][attempted, :m.dim, :m.dim], nis=rec.nis[sl][attempted],
                accepted=ok[attempted])
            updates[m.name] = {"used": int(ok.sum()), "rejected": int((attempted & ~ok).sum()),
                               "outside_imu_span": int((~attempted).sum()),
                               "reacquired": int(rec.reset[sl].sum())}
        stats = {
            "reacquisitions": resets,
            "epochs": int(n_ep),
            "imu_samples_processed": int(epochs[-1] - i_start),
            "start_time_s": float(t_imu[i_start]),
            "end_time_s": float(t_imu[-1]),
            "epoch_store_bytes": int(store.nbytes),
            "epoch_store_on_disk": bool(store.on_disk),
            "forward_wall_s": time.perf_counter() - wall0,
            "updates": updates,
        }
        return ForwardRun(t_imu[epochs], epochs, is_output, store, layout, innovations, stats)
    except BaseException:  # divergence, Ctrl-C: the caller never gets the store to close
        store.close()
        raise
