"""A training run's folder: one writer at a time, never reused by accident, files written whole.

* :class:`RunDirectory` takes an exclusive lock on ``<dir>/.revqom.lock`` (``fcntl.flock``)
  for as long as the run writes there, so a second ``revqom-train`` into the same folder
  is refused at once instead of mixing its checkpoints with the first's; the lock goes
  with the process, whatever way it ends.
* A folder that already holds a run is refused unless the run resumes it (``--model_dir``)
  or is told to overwrite it (``--overwrite``, which first removes the earlier run's
  outputs, so a stale ``net_epoch2.pth`` can never become the latest).
* :func:`atomic_write` writes a file to a temporary name in the same folder, fsyncs it and
  renames it into place (then fsyncs the folder): a crash leaves the old file or the new
  one, never a truncated one.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import UserError

LOCK_NAME = ".revqom.lock"
#: what a run writes into its folder (removed by ``--overwrite``)
RUN_OUTPUTS = ("net_epoch*.pth", "train_state_epoch*.pth", "net_epoch_bestval_at*.pth", "latest.pth", "config.yaml",
               "events.out.tfevents.*", "eval*.yaml", "eval_summary*.json", "codebook_fingerprints.json")


class RunDirectoryError(UserError, ValueError):
    """The run folder is in use by another run, or holds a run that would be overwritten."""


def run_outputs(folder: Path) -> list[Path]:
    """The files of an earlier run in ``folder`` (see :data:`RUN_OUTPUTS`)."""
    return sorted({p for pattern in RUN_OUTPUTS for p in folder.glob(pattern)})


class RunDirectory:
    """The folder a training run writes into, locked while the run lasts (a context manager).

    Args:
        folder: the run folder (created if missing).
        resume: the run continues the one in ``folder`` (its outputs are expected).
        overwrite: remove an earlier run's outputs first instead of refusing the folder.
    """

    def __init__(self, folder: str | os.PathLike, resume: bool = False, overwrite: bool = False) -> None:
        self.folder = Path(folder)
        self.resume = resume
        self.overwrite = overwrite
        self._handle: int | None = None

    def __enter__(self) -> RunDirectory:
        self.folder.mkdir(parents=True, exist_ok=True)
        handle = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(handle)
            raise RunDirectoryError(f"{self.folder} is in use by another run (it holds {LOCK_NAME}): "
                                    "wait for it, or write somewhere else") from None
        os.ftruncate(handle, 0)
        os.write(handle, f"{os.getpid()}\n".encode())
        self._handle = handle
        try:
            self._claim()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _claim(self) -> None:
        earlier = run_outputs(self.folder)
        if self.resume or not earlier:
            return
        if not self.overwrite:
            names = ", ".join(p.name for p in earlier[:4]) + (" ..." if len(earlier) > 4 else "")
            raise RunDirectoryError(f"{self.folder} already holds a run ({names}): resume it with --model_dir "
                                    f"{self.folder}, pass --overwrite to replace it, or choose another --out")
        for path in earlier:
            path.unlink()

    def __exit__(self, *exc: object) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            os.close(self._handle)
            self._handle = None


@contextmanager
def _temporary_beside(path: Path) -> Iterator[Path]:
    """A temporary file name in ``path``'s folder, removed unless renamed into place."""
    descriptor, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(descriptor)
    temporary = Path(name)
    try:
        yield temporary
    finally:
        temporary.unlink(missing_ok=True)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Write ``path`` whole or not at all: ``write(temporary)`` fills a temporary file beside
    it, which is fsynced and renamed over ``path``; the folder is fsynced after."""
    path = Path(path)
    with _temporary_beside(path) as temporary:
        write(temporary)
        with open(temporary, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)
    return path
