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


def check_format(data: object, where: object, kind: str, name: str, version: int,
                 error: type[QrkitError]) -> None:
    """Raise `error` unless `data` is a dict marked `"format": name` at `"format_version": version`."""
    if not isinstance(data, dict) or data.get("format") != name:
        raise error(f"{where}: not a qrkit {kind}")
    if data.get("format_version") != version:
        raise error(f"{where}: {kind} format version {data.get('format_version')!r}, this qrkit reads {version}")
