"""How every console script of the package ends: one line for user errors, clean Ctrl-C.

:func:`run_tool` runs a tool's ``main(argv)``: a :class:`~revqom_plugin.errors.UserError`
(or a missing / unreadable file) is printed as ``<prog>: error: <message>`` and gives exit
status 2 (as argparse's usage errors); Ctrl-C prints ``<prog>: interrupted`` and gives 130 (the tools write their files
atomically, so nothing half-written is left); ``--debug`` anywhere in the arguments shows
the full traceback instead. Anything else is a bug and is raised as it is.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

from .errors import UserError

#: exceptions that are the user's, not the program's
USER_ERRORS = (UserError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)
DEBUG_FLAG = "--debug"
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


def run_tool(prog: str, main: Callable[[list[str]], int], argv: Sequence[str] | None = None) -> int:
    """``main(argv)`` (``sys.argv[1:]`` by default, ``--debug`` removed) with the package's error convention."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG_FLAG in args
    args = [a for a in args if a != DEBUG_FLAG]
    try:
        return int(main(args) or 0)
    except SystemExit as exit_:  # argparse: --help (0) and usage errors (2, already printed)
        if isinstance(exit_.code, int) or exit_.code is None:
            return int(exit_.code or 0)
        print(f"{prog}: error: {exit_.code}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except USER_ERRORS as error:
        if debug:
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
