"""Whether a ping's navigation is good enough for a consumer that places the ping against others.

Issue 17 item 2: ``NavState.valid`` means "position σ within navigation's own (coarse) limit"; every
consumer refuses or down-weights pings whose position or altitude σ exceeds *its own* limit, and says so
in its health. The mapper and the trigger use :func:`nav_refusal` (one rule, so that a ping the mapper
refuses the trigger refuses too); the tracker down-weights instead (services/obstacle_tracker/service.py).

Which σ:

* horizontal: ``NavState.coast_sigma_m``, the position error accrued since velocity over ground was
  last measured, not the absolute ``position_covariance``. A map (and an object found in it) is built
  from many pings; what misplaces this ping's points *against the earlier pings'* is only the error
  those pings do not share. A heading bias grows the absolute σ with the distance from the start
  (1.5 m at 290 m) while the map stays locally consistent, so a limit on it would stop a long survey
  for no local error at all.
* vertical: ``NavState.altitude_sigma_m``, the σ of the altitude the heights are measured from
  (height = altitude − the echo's drop: an altitude error is a height error, one to one). None where the
  altitude has no σ (a median of DVL beams, a raw altimeter range): not refused, and counted apart by
  the caller (:func:`altitude_sigma_unknown`), because refusing it would refuse every ping of a vehicle
  whose navigation tracks no seafloor plane.

A σ exactly at the limit is accepted; only one above it is refused.
"""

from __future__ import annotations

from typing import Protocol

__all__ = ["NavLimitState", "altitude_sigma_unknown", "nav_refusal"]


class NavLimitState(Protocol):
    """What :func:`nav_refusal` reads of a ``schemas.nav.NavState``."""

    coast_sigma_m: float
    altitude_m: float | None
    altitude_sigma_m: float | None


def nav_refusal(
    nav: NavLimitState, max_coast_sigma_m: float, max_altitude_sigma_m: float
) -> tuple[str, str] | None:
    """``(reason, text)`` when ``nav`` exceeds a limit, else None.

    ``reason``: ``nav_coast_sigma`` (``coast_sigma_m > max_coast_sigma_m``) or ``nav_altitude_sigma``
    (``altitude_sigma_m > max_altitude_sigma_m``; an unknown σ passes). ``text`` names the σ and the
    limit. The horizontal test comes first: a coasting ping is refused as such whatever its altitude.
    """
    coast = float(nav.coast_sigma_m)
    if not coast <= max_coast_sigma_m:  # NaN refused too (the schema forbids it; a core view may not)
        return (
            "nav_coast_sigma",
            f"coast σ {coast:.4g} m > max_coast_sigma_m {max_coast_sigma_m:g} m (navigation coasting "
            "without velocity over ground)",
        )
    alt_sigma = nav.altitude_sigma_m
    if alt_sigma is not None and not float(alt_sigma) <= max_altitude_sigma_m:
        return (
            "nav_altitude_sigma",
            f"altitude σ {float(alt_sigma):.4g} m > max_altitude_sigma_m {max_altitude_sigma_m:g} m",
        )
    return None


def altitude_sigma_unknown(nav: NavLimitState) -> bool:
    """True when ``nav`` has an altitude but no σ for it (accepted by :func:`nav_refusal`, counted apart)."""
    return nav.altitude_m is not None and nav.altitude_sigma_m is None
