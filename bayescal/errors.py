"""Exceptions of the calibration pipeline.

Every error a user can cause (a bad experiment config, a missing / corrupted / foreign campaign store, too
few runs for a surrogate, ...) is a :class:`BayescalError` whose message is one line that names the field or
file at fault. The CLI prints it as ``bayescal: error: <message>`` and exits with status 2.
"""

from __future__ import annotations


class BayescalError(Exception):
    """Base class: a user-facing, one-line error."""


class ExperimentConfigError(BayescalError, ValueError):
    """The experiment TOML is unreadable, has an unknown key, or a missing / out-of-range value."""


class StoreError(BayescalError):
    """A campaign store is missing, corrupted, locked by a live run, or was made from another config."""


class SurrogateError(BayescalError):
    """The surrogate cannot be fitted (too few runs) or a saved one does not match its data."""


class SimulatorError(BayescalError):
    """A simulator cannot be found, imported, or rejects the experiment's model before any run."""
