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


class MissingDependencyError(UserError, ImportError):
    """An optional dependency is not installed (or does not import); the message says how to get it."""


#: optional module -> (what needs it, how to install it)
OPTIONAL_DEPENDENCIES = {
    "opencood": ("training, evaluation and the OpenCOOD bridge",
                 "pip install 'revqom-plugin[opencoodx]' spconv==2.3.8 (spconv-cuXXX on GPU machines), or "
                 "OpenCOOD main from its source (docs/opencood.md)"),
    "open3d": ("the synthetic LiDAR generator and DAIR-V2X point clouds",
               "pip install 'revqom-plugin[sim]' (on Debian/Ubuntu open3d also needs: apt-get install libusb-1.0-0)"),
    "spconv": ("OpenCOOD's voxelisation",
               "pip install spconv==2.3.8 (CPU) or the spconv-cuXXX wheel of your CUDA version"),
    "vector_quantize_pytorch": ("the reference quantizer of revqom-bench-codec",
                                "pip install 'revqom-plugin[dev]'"),
}


def require(module: str) -> object:
    """``importlib.import_module(module)`` for an optional dependency of :data:`OPTIONAL_DEPENDENCIES`.

    Raises:
        MissingDependencyError: the module is missing or fails to import (a missing shared
            library, say); the message names what needs it, the import error and the install step.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        purpose, install = OPTIONAL_DEPENDENCIES[module.split(".")[0]]
        raise MissingDependencyError(f"{module} is needed for {purpose} but does not import ({error}); "
                                     f"install it: {install}") from error
