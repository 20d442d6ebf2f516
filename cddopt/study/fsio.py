"""The one way cddopt writes an output file: atomically, never through a symlink.

Every file cddopt writes — ``results.h5``, the shard files, ``tables.*``,
``report.html``, figures, cache entries — goes through :func:`atomic_write`:

1. The target must be absent or a regular file.  A symlink (even one pointing at a
   regular file), a directory, a FIFO, a socket or a device (``/dev/null``) is
   refused with :class:`OutputRefused` (an ``OSError``: the CLI exits 3).
2. The data goes to a temporary file beside the target, named
   ``.<target>~<host>~<pid>~<random>.tmp`` and created with
   ``O_CREAT | O_EXCL | O_NOFOLLOW``: a name planted in advance (a symlink to
   somewhere else, or any file) makes the open fail instead of being followed or
   reused.  The random part is 64 bits from :mod:`secrets`.
3. The temporary file is flushed (``fsync`` when ``durable``), the target checked
   again, and the temporary file renamed over the target (:func:`os.replace`,
   atomic on POSIX: a reader sees the old file or the new one, never a part), or,
   with ``exclusive=True``, hard-linked to it (fails if the target appeared
   meanwhile: first writer wins).
4. On any failure the temporary file is removed; the target is untouched.

A writer killed between steps 2 and 3 leaves its temporary file behind; the host
and pid in its name let :func:`remove_dead_temps` remove it once that process is
gone, and never while it is alive (``cddopt cache clear`` relies on that).  That is
the one cleaner of temporary files, and :func:`temp_path` the one temporary-name
scheme (the write probe of :func:`probe_writable` uses it too).

Folder locks (:func:`folder_lock`): one run per output folder, runs sharing a cache,
``cache clear`` alone.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import socket
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from cddopt.errors import CddoptError

__all__ = ["HOST", "LOCK_NAME", "TEMP_RE", "FolderBusy", "OutputRefused", "atomic_write",
           "check_folder", "check_target", "folder_lock", "is_temp_file", "make_folder",
           "probe_writable",
           "remove_dead_temps", "temp_owner_alive", "temp_path"]

#: Host name as written into temporary file names (``~`` replaced).
HOST: str = socket.gethostname().replace("~", "-")

#: ``.<target>~<host>~<pid>~<hex>.tmp`` — the only temporary-file scheme of cddopt.
TEMP_RE = re.compile(r"^\.(?P<target>.+)~(?P<host>[^~/]*)~(?P<pid>\d+)~(?P<token>[0-9a-f]+)\.tmp$")

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
#: errno of ``os.link`` on file systems without hard links (some FUSE, SMB, FAT).
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS}
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


class OutputRefused(CddoptError, OSError):
    """An output path is not a place cddopt writes to (symlink, device, FIFO, folder)."""


def _kind(mode: int) -> str:
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_target(path: str | Path) -> Path:
    """Refuse an output path that exists and is not a regular file.

    Parameters
    ----------
    path : path-like
        The file about to be written.

    Returns
    -------
    Path

    Raises
    ------
    OutputRefused
        ``path`` is a symbolic link, a folder, a FIFO, a socket or a device.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path
    if not stat.S_ISREG(st.st_mode):
        raise OutputRefused(f"refusing to write {path}: it is {_kind(st.st_mode)}; cddopt "
                            "writes only regular files (give a path to a new or regular file)")
    return path


def make_folder(folder: str | Path, root: str | Path | None = None) -> Path:
    """Create ``folder`` (and its parents) as real folders, never through a symlink.

    Every folder cddopt writes into goes through here (the run folder's ``shards/``, a
    figures folder, the cache's stage and quarantine folders), as every file goes
    through :func:`atomic_write`.

    Parameters
    ----------
    folder : path-like
    root : path-like, optional
        A folder ``folder`` must stay inside (the run folder, the cache): each component
        below ``root`` is checked (created if missing) to be a folder, not a symlink, so
        nothing planted there leads a write outside ``root``.  ``root`` itself is the
        user's choice and is not checked.  Without ``root`` only ``folder`` itself is
        checked.

    Returns
    -------
    Path

    Raises
    ------
    OutputRefused
        A component is a symlink, or exists and is not a folder.
    OSError
        A folder cannot be created.
    """
    folder = Path(folder)
    if root is None:
        folder.parent.mkdir(parents=True, exist_ok=True)
        _make_one_folder(folder)
        return folder
    root = Path(root)
    try:
        parts = folder.relative_to(root).parts
    except ValueError:
        raise OutputRefused(f"refusing to write into {folder}: it is not inside {root}") \
            from None
    if any(p in ("..", ".") for p in parts):
        raise OutputRefused(f"refusing to write into {folder}: it leaves {root}")
    root.mkdir(parents=True, exist_ok=True)
    here = root
    for part in parts:
        here = here / part
        _make_one_folder(here)
    return folder


def _make_one_folder(path: Path) -> None:
    """Create the folder ``path`` if missing; refuse a symlink or a non-folder there."""
    try:
        os.mkdir(path)
        return
    except FileExistsError:
        pass
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise OutputRefused(f"refusing to write into {path}: it is {_kind(st.st_mode)}; cddopt "
                            "writes only into real folders (remove it, or choose another path)")


def check_folder(folder: str | Path, root: str | Path) -> bool:
    """Whether ``folder`` exists as real folders (no symlink) everywhere below ``root``.

    The read-side twin of :func:`make_folder` (creates nothing): False when a component
    is missing; :class:`OutputRefused` when one is a symlink or not a folder.
    """
    here = Path(root)
    for part in Path(folder).relative_to(here).parts:
        here = here / part
        try:
            st = os.lstat(here)
        except FileNotFoundError:
            return False
        if not stat.S_ISDIR(st.st_mode):
            raise OutputRefused(f"refusing to use {here}: it is {_kind(st.st_mode)}, not a "
                                "real folder")
    return True


def atomic_write(path: str | Path, data: bytes | str, *, durable: bool = True,
                 exclusive: bool = False, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` atomically (module notes).

    Parameters
    ----------
    path : path-like
        The target; its folder must exist.
    data : bytes or str
        The content (``str`` is written as UTF-8).
    durable : bool
        ``fsync`` the file before publishing it and the folder after.
    exclusive : bool
        Publish only if the target does not exist (``FileExistsError`` otherwise,
        the existing file untouched).
    mode : int
        Permission bits of a new file (before the umask).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputRefused
        The target is not a regular file (see :func:`check_target`).
    FileExistsError
        ``exclusive`` and the target exists.
    OSError
        The folder is not writable, the disk is full, ...; nothing is left behind.
    """
    path = check_target(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    tmp = temp_path(path)
    fd = _create_new(tmp, mode)
    try:
        try:
            _write_all(fd, data, durable)
        finally:
            os.close(fd)
        check_target(path)  # again: it may have been replaced while we wrote
        _publish(tmp, path, exclusive)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if durable:
        _fsync_dir(path.parent)
    return path


def temp_path(path: str | Path) -> Path:
    """A new temporary name beside ``path``: ``.<name>~<host>~<pid>~<random>.tmp``."""
    path = Path(path)
    return path.parent / f".{path.name}~{HOST}~{os.getpid()}~{secrets.token_hex(8)}.tmp"


def _create_new(path: Path, mode: int = 0o644) -> int:
    """Open a new file for writing: fails if any file, or a symlink, has that name."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, mode)


def _write_all(fd: int, data: bytes, durable: bool) -> None:
    """Write every byte of ``data`` to ``fd`` (``fsync`` it when ``durable``)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    if durable:
        os.fsync(fd)


def _publish(tmp: Path, path: Path, exclusive: bool) -> None:
    """Rename ``tmp`` over ``path``, or with ``exclusive`` hard-link it (first writer wins)."""
    if not exclusive:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path, follow_symlinks=False)
    except OSError as exc:
        if exc.errno not in _NO_HARD_LINKS:
            raise
        # a file system without hard links: check, then rename (a concurrent
        # writer of the same target may win the last rename; the cache then
        # still holds one complete file)
        if os.path.lexists(path):
            raise FileExistsError(errno.EEXIST, "exists", str(path)) from None
        os.replace(tmp, path)
    else:
        os.unlink(tmp)


def probe_writable(folder: str | Path, size: int = 65536) -> None:
    """Create ``folder``, then write, ``fsync`` and remove a probe file of ``size`` bytes.

    The probe has a temporary-file name (:func:`temp_path`), so a probe left by a
    killed process is recognised and removed like any other temporary file.

    Raises
    ------
    OSError
        The folder cannot be created or is not writable (read-only, full, ...);
        the probe is removed.
    """
    folder = Path(folder)
    probe = temp_path(folder / "cddopt-probe")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = _create_new(probe)
        try:
            _write_all(fd, b"\0" * size, durable=True)
        finally:
            os.close(fd)
        probe.unlink()
    except OSError:
        try:
            probe.unlink()
        except OSError:
            pass
        raise


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def is_temp_file(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_write`'s temporary files."""
    return TEMP_RE.match(name) is not None


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temp_owner_alive(name: str) -> bool:
    """Whether the writer of a temporary file may still be writing it.

    True for a file of another host (its process cannot be checked from here)
    and for a running process of this host; False for a dead writer of this host
    or a name that is not a temporary file.
    """
    m = TEMP_RE.match(name)
    if not m:
        return False
    if m["host"] != HOST:
        return True
    pid = int(m["pid"])
    return pid == os.getpid() or _pid_alive(pid)


def remove_dead_temps(folder: str | Path, target: str | None = None, *,
                      max_age: float | None = None,
                      on_error: Callable[[Path, OSError], None] | None = None) -> int:
    """Remove the temporary files in ``folder`` whose writer (this host) has died.

    The one cleaner of temporary files: the cache's sweep and ``clear``, a run
    interrupted by Ctrl-C/SIGTERM and every publish of a file use it.

    Parameters
    ----------
    folder : path-like
    target : str, optional
        Only the temporary files of this target name.
    max_age : float, optional
        Also remove a live writer's file last modified more than ``max_age``
        seconds ago (s).
    on_error : callable, optional
        ``on_error(path, exc)`` for a file that cannot be removed (a vanished file
        is not an error); without it such errors are ignored (best effort).

    Returns
    -------
    int
        Number of files removed.
    """
    try:
        names = os.listdir(folder)
    except OSError:
        return 0
    now = time.time()
    removed = 0
    for name in names:
        m = TEMP_RE.match(name)
        if not m or (target is not None and m["target"] != target):
            continue
        path = Path(folder) / name
        try:
            if temp_owner_alive(name) and \
                    (max_age is None or now - path.stat().st_mtime <= max_age):
                continue
            path.unlink()
            removed += 1
        except FileNotFoundError:
            pass
        except OSError as exc:
            if on_error is not None:
                on_error(path, exc)
    return removed


# --------------------------------------------------------------------------- folder locks
#: Name of the lock file inside a locked folder (run folder or cache).
LOCK_NAME = ".cddopt.lock"


class FolderBusy(CddoptError, OSError):
    """A folder is locked by another running cddopt process (the CLI exits 3)."""


def _holder_text(fd: int) -> str:
    """The holder notes of a lock file: the last three, one line each."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 65536).decode("utf-8", "replace")
    except OSError:
        text = ""
    lines = [" ".join(line.split()) for line in text.splitlines() if line.strip()]
    return "; ".join(lines[-3:]) or "holder unknown"


@contextlib.contextmanager
def folder_lock(folder: str | Path, what: str, *, shared: bool = False,
                advice: str = "wait for it to finish") -> Iterator[Path]:
    """Hold an ``fcntl.flock`` lock on ``folder/.cddopt.lock`` for the block.

    Parameters
    ----------
    folder : path-like
        Created if missing.
    what : str
        What the folder is, for the message (``"output folder"``, ``"cache"``).
    shared : bool
        Take a shared lock (several holders: shards of one run, runs using one
        cache) instead of an exclusive one.
    advice : str
        What to do when the folder is busy, for the message.

    Yields
    ------
    Path
        The lock file.  An exclusive holder writes its pid, host, start time (UTC)
        and command line into it, and removes it when it is done; a shared holder
        appends them (and leaves the file).  The lock goes with the process: a
        killed holder releases it at once (its file stays, unlocked, and is reused).

    Raises
    ------
    FolderBusy
        Another process holds the lock (exclusively, or shared when an exclusive
        one is asked for); the message names it.
    OutputRefused
        The lock file is not a regular file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    fd, alone = _acquire(path, folder, what, shared, advice)
    try:
        _write_holder_note(fd, shared, alone)
        yield path
    finally:
        if not shared and _same_file(path, fd):
            # an exclusive holder removes its lock file (a process that opened it
            # meanwhile sees that it is gone and locks a new one: see _acquire)
            try:
                os.unlink(path)
            except OSError:
                pass
        os.close(fd)  # releases the lock


def _acquire(path: Path, folder: Path, what: str, shared: bool,
             advice: str) -> tuple[int, bool]:
    """Open and lock the lock file ``path``; return its descriptor and whether we are alone."""
    while True:
        fd, alone = _try_lock(path, folder, what, shared, advice)
        if _same_file(path, fd):
            return fd, alone
        os.close(fd)  # the holder before us removed the file: lock the new one


def _try_lock(path: Path, folder: Path, what: str, shared: bool,
              advice: str) -> tuple[int, bool]:
    """One attempt to lock ``path`` without waiting; :class:`FolderBusy` if it is held."""
    import fcntl

    check_target(path)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | _NOFOLLOW | _CLOEXEC, 0o644)
    try:
        alone = False
        if shared:  # alone? then the notes of earlier holders are stale: drop them
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                alone = True
                os.ftruncate(fd, 0)
            except (BlockingIOError, OSError):
                pass
        fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder_text(fd)
        os.close(fd)
        raise FolderBusy(f"{what} {folder} is in use by another cddopt process "
                         f"({holder}); {advice}") from None
    except BaseException:
        os.close(fd)
        raise
    return fd, alone


def _write_holder_note(fd: int, shared: bool, alone: bool) -> None:
    """Write who holds the lock (pid, host, UTC start, command line) into the lock file."""
    import datetime as _dt
    import sys

    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    argv = list(sys.argv) or [""]
    argv[0] = "cddopt" if argv[0].endswith(("__main__.py", "cddopt")) else \
        os.path.basename(argv[0])
    line = f"pid {os.getpid()} on host {HOST}, started {started}: {' '.join(argv)}"
    line = " ".join(line.split())[:1000] + "\n"
    try:
        if shared:
            if not alone and os.fstat(fd).st_size > 65536:  # keep the notes short
                os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_END)
        else:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, line.encode("utf-8", "replace"))
    except OSError:
        pass  # the lock holds without its note


def _same_file(path: Path, fd: int) -> bool:
    try:
        a, b = os.stat(path, follow_symlinks=False), os.fstat(fd)
    except OSError:
        return False
    return (a.st_ino, a.st_dev) == (b.st_ino, b.st_dev)


# --------------------------------------------------------------------------- folder publish
_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` atomically (Linux ``renameat2(RENAME_EXCHANGE)``);
    False where the system or file system cannot."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _carry(src: Path, dst: Path, skip: set[str]) -> None:
    """Hard-link (copy where links are not supported) everything of ``src`` into ``dst``,
    folders recreated, except the names in ``skip`` and temporary files; symlinks are
    carried as they are (never followed)."""
    import shutil

    for entry in os.scandir(src):
        if entry.name in skip or is_temp_file(entry.name):
            continue
        target = dst / entry.name
        if entry.is_dir(follow_symlinks=False):
            os.mkdir(target)
            _carry(Path(entry.path), target, set())
            continue
        try:
            os.link(entry.path, target, follow_symlinks=False)
        except OSError as exc:
            if exc.errno not in _NO_HARD_LINKS:
                raise
            if entry.is_symlink():
                os.symlink(os.readlink(entry.path), target)
            elif entry.is_file(follow_symlinks=False):
                shutil.copy2(entry.path, target, follow_symlinks=False)


def _remove_tree(path: Path) -> None:
    """Remove a staging or old folder of :func:`publish_folder` (best effort)."""
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def remove_dead_stages(folder: str | Path) -> int:
    """Remove the staging folders (temporary names beside ``folder``) that killed
    :func:`publish_folder` calls of this host left; returns how many."""
    folder = Path(folder)
    removed = 0
    try:
        names = os.listdir(folder.parent)
    except OSError:
        return 0
    for name in names:
        m = TEMP_RE.match(name)
        if not m or m["target"] != folder.name or temp_owner_alive(name):
            continue
        path = folder.parent / name
        if path.is_dir() and not path.is_symlink():
            _remove_tree(path)
            removed += 1
    return removed


def publish_folder(folder: str | Path, files: dict[str, bytes | str], *,
                   durable: bool = True) -> Path:
    """Replace the files ``files`` (name → content) of the existing ``folder`` as a whole.

    The new files are written into a staging folder beside ``folder`` (a temporary name,
    :func:`temp_path`), with everything else ``folder`` holds hard-linked in (its lock
    file too, so a lock held on it stays held); then the two folders are swapped in one
    atomic ``renameat2(RENAME_EXCHANGE)`` and the old one removed.  A refused, failed or
    killed publish leaves the old folder as it was, or the new one complete, never a
    mix.  (Where the exchange is not supported — not Linux, or a file system without it
    — the old folder is renamed aside and the new one renamed in: a kill between the two
    renames leaves both under their temporary names.)  A folder holding the current
    directory is written file by file instead.  Staging folders of killed
    publishes are removed by the next one (:func:`remove_dead_stages`).

    Raises
    ------
    OutputRefused
        A target name in ``folder`` is a symlink, folder, FIFO or device (nothing
        changed).
    OSError
        The staging folder cannot be written (nothing changed).
    """
    folder = Path(os.path.abspath(folder))
    for name in files:
        check_target(folder / name)
    cwd = Path.cwd()
    if folder == cwd or folder in cwd.parents:  # the process lives in it: file by file
        for name, data in files.items():
            atomic_write(folder / name, data, durable=durable)
        return folder
    remove_dead_stages(folder)
    stage = temp_path(folder)
    os.mkdir(stage)
    try:
        for name, data in files.items():
            atomic_write(stage / name, data, durable=durable)
        _carry(folder, stage, set(files))
        for name in files:  # again: one may have been planted meanwhile
            check_target(folder / name)
        if not _exchange(stage, folder):
            aside = temp_path(folder)
            os.rename(folder, aside)
            os.rename(stage, folder)
            stage = aside
    except BaseException:
        _remove_tree(stage)
        raise
    if durable:
        _fsync_dir(folder.parent)
    _remove_tree(stage)  # now the old folder
    return folder
