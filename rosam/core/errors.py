"""User-facing errors: the CLI prints their message on one line and exits with status 2."""


class RosamError(Exception):
    """An error caused by the user's input (bad source name, missing file, bad config)."""


class SourceError(RosamError):
    """A source cannot be opened or its header cannot be read."""


class ConfigError(RosamError):
    """A configuration file or key is invalid."""
