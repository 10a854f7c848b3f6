"""The one exception family that the CLI turns into a one-line message and exit code 2.

Anything a user can get wrong (a config file, a preset name, an impossible world) raises a
`QrkitError` subclass with a message that names the problem; everything else is a bug and keeps
its traceback.
"""


class QrkitError(Exception):
    """Base class for errors caused by user input rather than by a bug."""


class ConfigError(QrkitError):
    """A config value, key, file or preset is invalid; the message names the field."""


class WorldGenerationError(QrkitError):
    """The world constraints cannot be met (too many cubes, start–goal distance impossible)."""
