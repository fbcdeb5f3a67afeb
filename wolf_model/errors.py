"""User-facing errors of the world-model package (printed as one line by the CLI)."""


class ModelError(Exception):
    """A problem the user can fix: bad checkpoint, unreadable dataset, unknown config."""
