"""Interception evidence: which ranges to Target 2 the state machine may take as "the target is close" (pure).

The state machine (``companion.core.statemachine``, "Interception") declares an interception from the
closest range to Target 2 it is given (``Facts.closest_range_m``): a range collapse, or a target seen close
and then lost. One guardian's range alone used to be enough, so a false constant range (a frozen or
spoofed sensor) near the capture radius declared it. Here a range is evidence only when something else
corroborates it:

* the two ranges agree: both guardians have a return and the pair can come from one point, i.e. the
  triangle inequality ``|d1 - d2| <= |p1 - p2| <= d1 + d2`` holds within ``agreement_sigma`` standard
  deviations of the difference (or sum) of two readings; or
* the range agrees with the estimate: ``|d_i - |p_i - s|| <= agreement_sigma * sqrt(sigma^2 + u^T P u)``,
  with ``s`` and ``P`` the estimate's position and position covariance and ``u`` the unit vector from
  the guardian to ``s`` (the estimate's range variance, to first order).

:func:`closest_corroborated_range_m` returns the closest corroborated range; a return that nothing
corroborates is replaced by the estimate's range from that guardian (the best evidence of the distance
there is), so it neither shows the target close nor counts as "no return" (which would start the loss
rule). NaN only when neither guardian has a return. Without a valid estimate (no Target 2 tracked: the
machine does not look for an interception) the ranges are taken as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EvidenceConfig:
    range_sigma_m: float  # a range reading's standard deviation (estimator.range_sigma_m)
    agreement_sigma: float = 3.0  # how many standard deviations "agree" allows

    def __post_init__(self) -> None:
        if not (math.isfinite(self.range_sigma_m) and self.range_sigma_m > 0):
            raise ValueError(f"range_sigma_m must be a positive number, got {self.range_sigma_m!r}")
        if not (math.isfinite(self.agreement_sigma) and self.agreement_sigma > 0):
            raise ValueError(f"agreement_sigma must be a positive number, got {self.agreement_sigma!r}")


def ranges_agree(range_a_m: float, range_b_m: float, baseline_m: float, cfg: EvidenceConfig) -> bool:
    """Both returns can come from one point: ``|d1 - d2| <= |p1 - p2| <= d1 + d2`` within the noise."""
    tolerance_m = cfg.agreement_sigma * math.sqrt(2.0) * cfg.range_sigma_m
    return abs(range_a_m - range_b_m) - tolerance_m <= baseline_m <= range_a_m + range_b_m + tolerance_m


def estimate_range(
    guardian_ned_m: np.ndarray, estimate_ned_m: np.ndarray, covariance: np.ndarray
) -> tuple[float, float]:
    """(range from the guardian to the estimate, that range's standard deviation to first order)."""
    gn, ge, gd = guardian_ned_m.tolist()
    sn, se, sd = estimate_ned_m.tolist()
    dn, de, dd = sn - gn, se - ge, sd - gd
    distance_m = math.sqrt(dn * dn + de * de + dd * dd)
    if distance_m == 0.0:
        return 0.0, math.sqrt(max(0.0, float(np.trace(covariance[:3, :3]))))
    u = np.array([dn, de, dd]) / distance_m
    variance = float(u @ covariance[:3, :3] @ u)
    return distance_m, math.sqrt(max(0.0, variance))


def closest_corroborated_range_m(
    ranges_m: tuple[float, float],
    guardians_ned_m: tuple[np.ndarray, np.ndarray],
    estimate_ned_m: np.ndarray | None,
    covariance: np.ndarray | None,
    cfg: EvidenceConfig,
) -> float:
    """The closest range the evidence supports (module doc); NaN when neither guardian has a return.

    ``ranges_m``: each guardian's range this tick (NaN: no return or refused); ``guardians_ned_m``: where
    each was when it measured; ``estimate_ned_m``/``covariance``: the estimate of Target 2 (None: none)."""
    present = [i for i in (0, 1) if math.isfinite(ranges_m[i])]
    if not present:
        return math.nan
    if estimate_ned_m is None or covariance is None:
        return min(ranges_m[i] for i in present)
    both = len(present) == 2
    agree = both and ranges_agree(
        ranges_m[0], ranges_m[1], float(np.linalg.norm(guardians_ned_m[0] - guardians_ned_m[1])), cfg
    )
    closest = math.inf
    for i in present:
        predicted_m, sigma_m = estimate_range(guardians_ned_m[i], estimate_ned_m, covariance)
        allowed_m = cfg.agreement_sigma * math.sqrt(cfg.range_sigma_m**2 + sigma_m**2)
        corroborated = agree or abs(ranges_m[i] - predicted_m) <= allowed_m
        closest = min(closest, ranges_m[i] if corroborated else predicted_m)
    return closest


__all__ = ["EvidenceConfig", "closest_corroborated_range_m", "estimate_range", "ranges_agree"]
