"""Exception types: every error the library raises on bad input is one of these."""

from __future__ import annotations


class LQGObsError(ValueError):
    """Base class of the library's input and model errors (a ``ValueError``)."""


class ModelError(LQGObsError):
    """A robot model is unusable: bad matrix shape, not PSD, uncontrollable, unobservable."""


class ScenarioError(LQGObsError):
    """A scenario name is unknown or a scenario file is malformed or incomplete."""


class LimitsUnmetError(ScenarioError):
    """A robot cannot rest within its limits at the scenario's noise: at rest its own noise
    leaves them with a probability above the share of p they are given."""


class NumericalError(LQGObsError):
    """A solver returned a solution that fails its own residual check."""
