"""The error figures of merit every run reports (summary.json of `swarm simulate`, `swarm replay` and
`swarm run`, and the columns of `swarm sweep`): one definition, from the sample times and the error
norms |f - f*| at those times."""

from __future__ import annotations

import numpy as np


def settling_time(t: np.ndarray, norm: np.ndarray, fraction: float = 0.05) -> float | None:
    """First time after which ``norm`` stays below ``fraction`` of its initial value; None if never."""
    thresh = fraction * norm[0]
    above = np.flatnonzero(norm >= thresh)
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def error_metrics(t: np.ndarray, norm: np.ndarray, *, settled_fraction: float | None = None) -> dict[str, float | None]:
    """The error part of a run's summary, from sample times ``t`` (T,) and error norms ``norm`` (T,).

    Keys, in this order: ``error_norm_initial``, ``error_norm_final`` (norm[0], norm[-1]);
    ``error_norm_settled_mean`` only if ``settled_fraction`` is given: the mean norm over the samples
    with t >= settled_fraction * t[-1] (the flight daemon: 0.9, the last tenth of the formation phase);
    ``settling_time_s`` (:func:`settling_time` at 5 %). With no samples every value is None; with one,
    the settling time is None (it never stays below a fraction of itself over a later sample).
    """
    t = np.asarray(t)
    norm = np.asarray(norm)
    out: dict[str, float | None] = {
        "error_norm_initial": float(norm[0]) if norm.size else None,
        "error_norm_final": float(norm[-1]) if norm.size else None,
    }
    if settled_fraction is not None:
        tail = norm[t >= t[-1] * settled_fraction] if t.size else norm
        out["error_norm_settled_mean"] = float(tail.mean()) if tail.size else None
    out["settling_time_s"] = settling_time(t, norm) if t.size > 1 else None
    return out
