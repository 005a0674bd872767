"""Whether the vehicle constraints (NHC, odometry) agree with GNSS in a finished forward run,
and how to back them off when they do not.

A constraint at the wrong angle (an unknown mounting), on a vehicle that slides, or with an
odometer that slips does not look wrong to the filter for long: it is a tight measurement, so
it wins over GNSS, and the gate then rejects GNSS instead. The signs: the constraint's own
updates are often rejected, its normalized innovations are far above their chi-square band,
or GNSS is rejected much more often than in a run without the constraints.
"""

from __future__ import annotations

import copy

import numpy as np

#: measurement names of the vehicle constraints
CONSTRAINTS = ("nhc", "odometry")
#: a constraint rejected by the gate more often than this is contradicted
MAX_REJECTED = 0.05
#: mean NIS per degree of freedom of its accepted updates above this: far out of its band
#: (the upper 99.99 % bound of the mean of even a few tens of correlated updates is below 3)
MAX_NIS_PER_DOF = 4.0
#: mean over rms of a component's accepted innovations above this: the constraint is biased
#: (a wrong angle makes every straight stretch's lateral innovation alike; a consistent one
#: scatters around zero, about 0.1 on simulated drives)
MAX_BIAS_RATIO = 0.5
#: GNSS rejected this much more often (absolute share) than without the constraints
MAX_EXTRA_GNSS_REJECTED = 0.05
#: the noise of a contradicted constraint is first inflated by this factor (a mild one, 3x,
#: can be worse than none: the constraint is then accepted and GNSS rejected instead)
INFLATION = 10.0


def _rejected_share(rec) -> float:
    return float(1.0 - np.mean(rec.accepted)) if len(rec) else 0.0


def gnss_rejected_share(innovations) -> float | None:
    """Share of GNSS velocity (else position) updates the gate rejected, None without any."""
    for name in ("gnss_vel", "gnss_pos"):
        rec = innovations.get(name)
        if rec is not None and len(rec):
            return _rejected_share(rec)
    return None


def gnss_suspect(innovations) -> bool:
    """Whether GNSS is rejected often enough, with constraints in the run, that a run without
    them is needed to tell whether they are the cause."""
    share = gnss_rejected_share(innovations)
    return (share is not None and share > MAX_EXTRA_GNSS_REJECTED
            and any(n in innovations for n in CONSTRAINTS))


def contradiction(innovations, baseline_gnss_rejected: float | None = None) -> str | None:
    """Why the constraints disagree with GNSS in a run (one phrase), or None when they agree.

    ``baseline_gnss_rejected``: the GNSS rejected share of a run without the constraints
    (None: unknown, that test is skipped)."""
    reasons = []
    for name in CONSTRAINTS:
        rec = innovations.get(name)
        if rec is None or len(rec) < 20:
            continue
        share = _rejected_share(rec)
        ok = rec.accepted & np.isfinite(rec.nis)
        nis = float(np.mean(rec.nis[ok])) / rec.dim if ok.any() else np.inf
        nu = rec.innovation[ok]
        bias = (np.abs(nu.mean(axis=0)) / np.sqrt(np.mean(nu**2, axis=0))).max() \
            if ok.sum() >= 20 else 0.0
        if share > MAX_REJECTED:
            reasons.append(f"{name}: {share:.0%} of its updates rejected by the gate")
        elif nis > MAX_NIS_PER_DOF:
            reasons.append(f"{name}: mean NIS {nis:.1f} per component (expected about 1)")
        elif bias > MAX_BIAS_RATIO:
            reasons.append(f"{name}: its innovations are biased (mean {bias:.0%} of their "
                           "rms)")
    if baseline_gnss_rejected is not None and any(n in innovations for n in CONSTRAINTS):
        share = gnss_rejected_share(innovations)
        if share is not None and share > baseline_gnss_rejected + MAX_EXTRA_GNSS_REJECTED:
            reasons.append(f"GNSS rejected {share:.0%} with the constraints against "
                           f"{baseline_gnss_rejected:.0%} without")
    return "; ".join(reasons) or None


def backed_off(measurements, step: str):
    """The measurement list with the vehicle constraints' noise inflated (``step`` "inflate")
    or the constraints left out ("off"); the other measurements are the same objects."""
    out = []
    for m in measurements:
        if m.name not in CONSTRAINTS:
            out.append(m)
        elif step == "inflate":
            m = copy.copy(m)
            m.sigma = m.sigma * INFLATION
            out.append(m)
    return out
