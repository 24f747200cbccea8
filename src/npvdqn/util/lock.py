"""One process at a time per results folder: a lock file beside the folder, held with flock.

Every command that writes a folder (`train`, `train --resume`, `--overwrite`, `study`, `sweep`,
`reproduce`, and `npvdqn.train(out=...)`) holds `PARENT/.NAME.lock` while it works on
`PARENT/NAME`, its staging folder (`.NAME.incoming`) and its temporaries. A second process on
the same folder stops at once with `FolderInUse` (one line, exit code 2) naming the holder's
pid, host, start time and command, which the holder writes into the lock file.

The lock is `fcntl.flock` on that file, so the operating system releases it when the holder
ends in any way (`kill -9` included): a lock left by a dead process is simply taken by the
next one, and the stale pid in the file is replaced. The file sits beside the folder, not in
it, because a run is swapped into place by renaming folders. The holder removes the file when
it is done; a process that opened the file just before it was removed notices that the path
no longer names the file it locked and tries again, so two holders never coexist.

Within one process the lock is re-entrant (a study holding its folder may train a run whose
folder is the same path); across processes it is exclusive. A held folder's lock covers every
folder inside it too: a process that would take one (a `train --overwrite` into a cell of a
running study) stops with `FolderInUse` naming the holder, except the holder's own tasks: a
job lends its folders to the processes it starts (Ray's workers) through `lent_env()`, the
random token of each lock it holds, which the lock file records. On a shared file system the
lock works as far as the file system implements flock (NFS v4 and Lustre do, across nodes).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import functools
import inspect
import json
import os
import secrets
import socket
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from npvdqn.errors import RunFolderError

_held: dict[Path, list] = {}  # lock path -> [fd, depth, created parent folders, token]
LENT = "NPVDQN_LOCKS_LENT"
"""The environment variable through which a holder lends its folders to its tasks (`lent_env`)."""


class FolderInUse(RunFolderError):
    """Another process holds the folder; the message names it (pid, host, start, command)."""


def lock_path(folder: str | Path) -> Path:
    """The lock file of `folder`: `.NAME.lock` beside it, symbolic links resolved (two
    spellings of one folder share one lock)."""
    where = Path(folder).resolve()
    return where.parent / f".{where.name}.lock"


def holder(folder: str | Path) -> dict | None:
    """What the lock file of `folder` says of its holder (pid, host, started, command), or
    None if there is no lock file or it is empty or unreadable; says nothing of whether the
    holder still runs."""
    try:
        data = json.loads(lock_path(folder).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _describe(info: dict | None) -> str:
    if not info:
        return "another process (it has not written its pid yet)"
    command = " ".join(str(a) for a in info.get("command", []))
    command = command if len(command) <= 120 else command[:117] + "..."
    return (f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"
            + (f": {command}" if command else ""))


def lent_env() -> dict[str, str]:
    """The environment for the processes this one starts to work in its folders (Ray's
    workers): the tokens of the locks it holds, so that its tasks may hold folders inside
    them."""
    tokens = [entry[3] for entry in _held.values()]
    return {LENT: ",".join(tokens)} if tokens else {}


def _holder_above(folder: Path) -> tuple[Path, dict | None] | None:
    """The nearest folder above `folder` (resolved) whose lock another process holds, and its
    record; None where there is none, or it is this process's or was lent to it."""
    lent = set(filter(None, os.environ.get(LENT, "").split(",")))
    for above in folder.parents:
        path = above.parent / f".{above.name}.lock"
        if above == above.parent or path in _held or not path.is_file():
            continue
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # free: a file left by a killed holder
        except BlockingIOError:
            info = _read_holder(path)
            if not (info and info.get("token") in lent):
                return above, info
        except OSError:
            pass
        finally:
            os.close(fd)
    return None


def _mkdirs(folder: Path) -> list[Path]:
    """Create `folder` and its missing parents; the ones created, deepest first."""
    missing = []
    for path in (folder, *folder.parents):
        if path.exists():
            break
        missing.append(path)
    folder.mkdir(parents=True, exist_ok=True)
    return missing


def _acquire(path: Path, folder: Path) -> tuple[int, list[Path]]:
    try:
        created = _mkdirs(path.parent)
    except OSError as error:
        raise _cannot_write(folder, path, error) from None
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as error:
            _remove_empty(created)
            raise _cannot_write(folder, path, error) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            _remove_empty(created)
            raise FolderInUse(f"invalid out={str(folder)!r}: the folder is in use by "
                              f"{_describe(_read_holder(path))}; wait for it to end or give "
                              "another folder") from None
        except OSError as error:
            os.close(fd)
            _remove_empty(created)
            raise _cannot_write(folder, path, error) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, created
        os.close(fd)  # the holder removed the file after we opened it: open the new one


def _cannot_write(folder: Path, path: Path, error: OSError) -> RunFolderError:
    return RunFolderError(f"invalid out={str(folder)!r}: cannot write in {path.parent} "
                          f"({error.strerror or error}: its lock file {path.name}); give a "
                          "folder you can write")


def _read_holder(path: Path) -> dict | None:
    """The holder's record; it is written just after the lock is taken, so wait a moment
    for an empty file to fill."""
    for _ in range(20):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
            continue
        return data if isinstance(data, dict) else None
    return None


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # deepest first
        try:
            folder.rmdir()
        except OSError:
            return


@contextlib.contextmanager
def hold(folder: str | Path) -> Iterator[Path]:
    """Hold the lock of `folder` for the `with` block; FolderInUse if another process holds
    it. Creates the folder's missing parents (and removes them again, if still empty, when
    the lock is released); never creates `folder` itself."""
    folder = Path(folder)
    path = lock_path(folder)
    if path.parent == Path(folder).resolve():  # the file system's root: no lock
        yield path
        return
    entry = _held.get(path)
    if entry is not None:
        entry[1] += 1
        try:
            yield path
        finally:
            entry[1] -= 1
        return
    above = _holder_above(folder.resolve())
    if above is not None:
        raise FolderInUse(f"invalid out={str(folder)!r}: it is inside {above[0]}, which is in "
                          f"use by {_describe(above[1])}; wait for it to end or give another "
                          "folder")
    fd, created = _acquire(path, folder)
    info = {"pid": os.getpid(), "host": socket.gethostname(),
            "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "command": [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv else [],
            "token": secrets.token_hex(8)}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    _held[path] = [fd, 1, created, info["token"]]
    try:
        yield path
    finally:
        del _held[path]
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)  # while still locked: a waiting opener sees it gone and retries
        os.close(fd)
        _remove_empty(created)


def holds_folder(param: str = "out") -> Callable:
    """Decorate a command so that it holds the lock of its folder argument `param` (see
    `hold`) for the whole call; the signature and docstring are kept (the CLI reads them)."""
    def decorate(function: Callable) -> Callable:
        signature = inspect.signature(function)

        @functools.wraps(function)
        def locked(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            with hold(bound.arguments[param]):
                return function(*args, **kwargs)

        return locked

    return decorate
