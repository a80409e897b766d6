"""The learner's error: under the package's one error base (``schemas/errors.py``)."""

from ..schemas.errors import ConfigError


class LearnError(ConfigError, ValueError):
    """A learner, tile coder or learner state was given something it cannot use.

    Raised for invalid configurations, malformed inputs (wrong shape, NaN) and state files
    that do not match. The message is one line, fit to be shown to a user as is; the command
    line shows it as every other :class:`~dynswitch.schemas.errors.DynswitchError`. A
    ``ValueError`` too, as numpy's and the standard library's refusals of a bad value are.
    """
