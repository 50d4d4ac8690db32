"""Fitting what the logs can tell: estimator noise, damping, thruster maps, controller gains."""

from dataclasses import dataclass, field


@dataclass
class FitResult:
    """What every target returns: the config fragment, a summary for people and
    scripts, and whether the fit converged (a failed fit exits non-zero)."""

    target: str
    fragment: dict
    summary: dict
    converged: bool = True
    warnings: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)  # name -> data for the fit report
