"""The one error base of the learner package."""


class LearnError(ValueError):
    """A learner, tile coder or learner state was given something it cannot use.

    Raised for invalid configurations, malformed inputs (wrong shape, NaN) and state files
    that do not match. The message is one line, fit to be shown to a user as is.
    """
