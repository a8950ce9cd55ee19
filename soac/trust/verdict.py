"""From evidence to a per-sensor verdict: ``ok``, ``review`` or ``unreliable``, with reasons.

``ok`` means: three standard deviations of every estimated parameter lie within the
tolerance, the residual against the other sensors' scene did not get worse, the estimate has
settled, and nothing about the drive (an unobservable time offset, an open scene, no overlap)
leaves a parameter unverified. ``unreliable`` means the evidence speaks against the estimate
(it fits worse than the prior, hit a correction bound, or is unconstrained by a wide margin);
``review`` is everything in between.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from soac.trust.schema import Residual, Spread

UNRELIABLE_FACTOR = 5.0
"""Three sigma beyond this many tolerances is unreliable, not merely worth a review."""
WORSE_FIT = 1.02
"""A residual more than 2% above the prior's, after moving, is a fit that got worse."""
MIN_OVERLAP = 0.1
"""Below this share of probe rays in trained space the evidence is thin."""
SETTLED_SHARE = 1 / 3
"""Movement over the last epoch above this share of the tolerance: not settled."""


@dataclass(frozen=True)
class Tolerance:
    rotation_deg: float
    translation_cm: float
    time_ms: float

    def exceeded(self, s: Spread, factor: float = 1.0) -> list[str]:
        out = []
        if s.rotation_deg is not None and s.rotation_deg > factor * self.rotation_deg:
            out.append(f"rotation {s.rotation_deg:.3g}° > {factor * self.rotation_deg:.3g}°")
        if s.translation_cm is not None and s.translation_cm > factor * self.translation_cm:
            out.append(
                f"translation {s.translation_cm:.3g} cm > {factor * self.translation_cm:.3g} cm"
            )
        if s.time_ms is not None and s.time_ms > factor * self.time_ms:
            out.append(f"time {s.time_ms:.3g} ms > {factor * self.time_ms:.3g} ms")
        return out


def per_group(fn: Callable[..., float], *spreads: Spread) -> Spread:
    """``fn`` over each group's values of ``spreads``; ``None`` where any of them is."""

    def one(group: str) -> float | None:
        values = [getattr(s, group) for s in spreads]
        return None if any(v is None for v in values) else fn(*(float(v) for v in values))

    return Spread(**{g: one(g) for g in Spread.model_fields})


def combine(*spreads: Spread, scale: float = 1.0) -> Spread:
    """Root-sum-square of independent error sources, times ``scale``."""
    return per_group(lambda *v: scale * math.sqrt(sum(x**2 for x in v)), *spreads)


def probe_spread(statistical: Spread, offset: Spread) -> Spread:
    """What the probe says of the estimate's error, per group: the larger of its
    statistical spread and the estimate's distance to its optimum.

    The probe's optimum is itself off the optimum of all the sensor's data by the probe's
    own noise, whose second moment is the statistical variance: with the estimate at that
    optimum the distance is that noise alone, and with it far away the distance is how far
    the estimate is off what the data prefer. Adding the two in quadrature counts the noise
    twice, up to √2 too wide where they are alike. Neither sees a bias the NeRFs share."""
    return per_group(max, statistical, offset)


def three_sigma(s: Spread) -> Spread:
    return per_group(lambda v: 3 * v, s)


def judge(
    *,
    residual: Residual | None,
    residual_name: str,
    overlap_fraction: float,
    uncertainty: Spread,
    last_epoch_change: Spread,
    change_from_prior: Spread,
    at_bound: list[str],
    time_kept: bool,
    time_note: str,
    open_scene: str | None,
    tolerance: Tolerance,
    self_trained: bool = False,
    scan: Residual | None = None,
    not_localised: str | None = None,
    better_minimum: str | None = None,
) -> tuple[str, list[str]]:
    """The verdict and its reasons, most decisive first; ``not_localised`` says that
    restarts a metre away fit as well as the estimate, ``better_minimum`` that one fitted
    clearly better (:mod:`soac.trust.restarts`)."""
    unreliable = [r for r in (not_localised, better_minimum) if r]
    review: list[str] = []
    if (
        scan is not None
        and tolerance.exceeded(change_from_prior, 0.5)
        and scan.after > WORSE_FIT * scan.before
    ):
        unreliable.append(
            f"its scans agree less than at the prior ({scan.before:.4g} → {scan.after:.4g}, "
            "scan consistency) after moving away from it"
        )
    if residual is None or not math.isfinite(residual.after) or residual.samples == 0:
        unreliable.append(
            "no evidence: none of its observations fall in space another sensor's NeRF "
            "was trained on"
        )
    else:
        moved = bool(tolerance.exceeded(change_from_prior, 0.5))
        if moved and residual.after > WORSE_FIT * residual.before:
            unreliable.append(
                f"{residual_name} got worse than at the prior "
                f"({residual.before:.4g} → {residual.after:.4g}) after moving away from it"
            )
        if overlap_fraction < MIN_OVERLAP:
            review.append(
                f"thin evidence: {100 * overlap_fraction:.0f}% of its probe rays fall in "
                "space another sensor's NeRF was trained on"
            )
    if at_bound:
        unreliable.append(
            f"correction at its bound ({', '.join(at_bound)}): the prior may be further "
            "off than the bound allows"
        )
    three = three_sigma(uncertainty)
    far = tolerance.exceeded(three, UNRELIABLE_FACTOR)
    # What a kept, unverified time offset may hide is part of the uncertainty: when that
    # leaves the sensor poorly constrained, the drive's unobservability is the cause, and
    # the first thing to read.
    time_decisive = bool(far) and time_kept
    if time_decisive:
        unreliable.append(time_note)
    if far:
        unreliable.append(
            f"poorly constrained: 3σ {'; '.join(far)} (×{UNRELIABLE_FACTOR:g} the tolerance)"
        )
    else:
        near = tolerance.exceeded(three)
        if near:
            review.append(f"uncertain: 3σ {'; '.join(near)}")
    still = tolerance.exceeded(last_epoch_change, SETTLED_SHARE)
    if still:
        review.append(f"not settled: moved {'; '.join(still)} over the last epoch")
    if self_trained:
        review.append(
            "no independent evidence: every NeRF it is checked against also learned from its "
            "own data at its moving pose, so a wrong pose can fit them"
        )
    if time_kept and not time_decisive:
        review.append(time_note)
    if open_scene:
        review.append(open_scene)
    if unreliable:
        return "unreliable", unreliable + review
    if review:
        return "review", review
    ok = "3σ within tolerance"
    if residual is not None:
        ok = f"{residual_name} {residual.before:.4g} at the prior, {residual.after:.4g} now; " + ok
    return "ok", [ok]


def against_unreliable(
    verdict: str, reasons: list[str], partners: list[str]
) -> tuple[str, list[str]]:
    """A sensor's verdict once the sensors whose NeRFs it was checked against are judged:
    where any of those is ``unreliable`` its scene sits in the wrong place, and a pose
    that fits it is no evidence of being right, so ``ok`` becomes ``review``.

    On `soac bench --trust` the 20° / 2 m prior's seed-1 LiDAR fitted the NeRFs of two
    cameras 2.8-3.5 m off and the reference camera's, and ended 169 cm off at 3σ 10.6 cm:
    nothing in its own evidence spoke against it."""
    if not partners:
        return verdict, reasons
    why = (
        f"checked against the NeRFs of {', '.join(partners)}, whose own verdict is "
        "unreliable: fitting a misplaced scene is no evidence"
    )
    if verdict == "ok":
        return "review", [why]
    return verdict, [*reasons, why]
