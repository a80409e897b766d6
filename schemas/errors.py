"""The one error hierarchy of dynswitch. Library code raises these; only the CLI prints them."""


class DynswitchError(Exception):
    """Base of every error dynswitch raises on purpose. Its message is one line for a user."""


class ConfigError(DynswitchError):
    """A configuration value is out of range or inconsistent."""


class RecordingError(DynswitchError):
    """A recording cannot be written, or an output would be overwritten without force."""


class ReadError(DynswitchError):
    """An input cannot be read or trusted: not a regular file, too large, not an MCAP, damaged,
    wrong schema, missing topics."""


class DeviceError(DynswitchError):
    """A rig device (servo bus, EMG source) failed in a way the loop cannot ride out."""
