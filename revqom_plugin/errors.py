"""The package's one error convention: problems with what the user gave are :class:`UserError`.

The command-line tools (:func:`revqom_plugin.cli.run_tool`) print such an error as one line
and exit with status 2; anything else is a bug and shows its traceback. Each room's typed
errors (bad hypes, bad messages, missing checkpoints, ...) derive from it and from the
built-in type that fits (mostly ``ValueError``), so callers can catch either.
"""


class UserError(Exception):
    """A problem with the user's input, files or settings, stated in one line."""


class UsageError(UserError, ValueError):
    """Options or arguments that are invalid or do not fit together."""
