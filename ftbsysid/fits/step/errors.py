"""The step fit's errors (ValueErrors, so that a caller's input checks catch them)."""

from __future__ import annotations


class StepFitError(ValueError):
    """A step fit that cannot be made; the message names the run."""


class NotAStepRun(StepFitError):
    """A run that is not a step run was given to the step fit."""


class StepNotFound(StepFitError):
    """No step event and the command never changes."""


class StepTooSmall(StepFitError):
    """The commanded step, or the moment increment it causes, is too small to fit."""
