"""The core's error types: every problem a user can cause is an ``InputError`` with a message
that names it, so front ends (CLI, operators) print one line instead of a traceback."""


class InputError(ValueError):
    """Bad input: geometry, arguments, or files. The message names the problem."""


class FormatError(InputError):
    """A stored texture file is missing, truncated, corrupt, or of an unknown version."""


class Cancelled(Exception):
    """A long job was cancelled by its driver; nothing was written."""
