"""User-facing errors: the CLI prints these as one line and exits non-zero (no traceback)."""


class WolfError(Exception):
    """A problem the user can fix (bad input, missing file, invalid option)."""
