"""How much the data taught the filter about a state: posterior against prior 1-sigma.

A state that the motion excites (a lever arm seen through turns and accelerations, a GNSS delay
seen through changes of velocity) ends with a sigma well below its prior; one that the motion
leaves unexcited keeps its prior, and its estimate is then only the prior's value. Reporting
the ratio says plainly which of the two a run got.
"""

from __future__ import annotations

#: posterior/prior sigma below which a state counts as observable, and as weakly observable
OBSERVABLE_RATIO = 0.5
WEAK_RATIO = 0.9


def observability_verdict(ratio: float) -> str:
    """'observable', 'weakly observable' or 'not observable' for a posterior/prior sigma ratio."""
    if ratio < OBSERVABLE_RATIO:
        return "observable"
    if ratio < WEAK_RATIO:
        return "weakly observable"
    return "not observable"


def state_report(name: str, unit: str, value: float, prior_sigma: float,
                 final_sigma: float) -> dict:
    """One estimated state: value, prior and final 1-sigma (state units), ratio and verdict."""
    ratio = float(final_sigma / prior_sigma) if prior_sigma > 0 else float("nan")
    return {"name": name, "unit": unit, "value": float(value),
            "prior_sigma": float(prior_sigma), "sigma": float(final_sigma),
            "sigma_ratio": ratio, "verdict": observability_verdict(ratio)}

