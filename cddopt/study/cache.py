"""The stage store: content-addressed HDF5 entries, safe against kills and corruption.

This module owns :class:`StageCache` (lookup, put, get-or-compute, the records of
hits, misses and quarantined entries), the entry layout and attributes, the
quarantine, and ``cache info/clear`` and the temp-file sweep.  What a key is lives in
:mod:`cddopt.study.keys`, how a payload is encoded in HDF5 (and its checksum) in
:mod:`cddopt.study.h5codec`, how a file is written and a folder locked in
:mod:`cddopt.study.fsio`.

Layout
------
One HDF5 file per entry::

    <root>/CACHEDIR.TAG                       (marks the folder as a cache for backup tools)
    <root>/<stage>/<key[:2]>/<key>.h5         a published entry
    <root>/<stage>/<key[:2]>/.<key>.h5~<host>~<pid>~<token>.tmp
                                              an entry being written (never read)
    <root>/quarantine/<stage>/<key>.<utc>.<pid>.h5 (+ .reason.txt)
                                              entries found corrupt, moved aside

``key`` is :func:`~cddopt.study.keys.stage_key` — the sha256 of a canonical JSON of
the stage name, the stage version and the inputs.  Every file is written by
:func:`cddopt.study.fsio.atomic_write`: to a temporary file in its own folder
(``O_EXCL``, ``O_NOFOLLOW``, random name), flushed and fsynced, then published
with a hard link that fails if the entry exists (first writer wins), which is
atomic on POSIX: a reader sees either no entry or a complete one, and a
writer killed at any moment leaves at most a temporary file, which is never read;
it is removed when that entry is next published (the rerun after a kill
recomputes exactly that entry), by :meth:`StageCache.sweep_temp` (writer dead or
file older than an hour) and by :meth:`StageCache.clear` (writer dead; a live
writer's temporary file is left to it).
No HDF5 file is ever opened for writing by two processes, so two runs can share
one cache without HDF5 ``BlockingIOError``.  If both compute the same entry, the
second finds it published and checks that it holds the payload it computed: one
key never holds two different payloads (:class:`CacheConflict` otherwise — a stage
that is not deterministic — and the stored entry is kept and used).

Each entry's root attributes hold the cache schema version
(:data:`SCHEMA_VERSION`), the stage name and version, the key, the creation time
(UTC, ISO 8601), the cddopt version, a JSON ``meta`` string and the sha256 of the
payload (:func:`~cddopt.study.h5codec.payload_digest`).  On read, an entry that
cannot be opened (truncated), whose checksum does not match (bit flip), whose schema/stage
version or key is not the expected one, or that cannot be decoded, is moved to
``quarantine/`` and reported as a miss with a reason
(:class:`CacheLookup`), so the caller recomputes it and can say so.
Entries are HDF5 files of format <= 1.10, opened with ``locking="best-effort"`` where
supported (:mod:`cddopt.study.h5codec`); a payload is what
:func:`~cddopt.study.h5codec.write_payload` stores.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import logging
import os
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py

from cddopt.study import fsio
from cddopt.study.errors import CacheConflict, CacheError
from cddopt.study.h5codec import (
    UntrustedFile,
    h5_file_image,
    open_untrusted,
    payload_digest,
    read_payload,
    write_payload,
)
from cddopt.study.keys import (
    KEY_RE,
    QUARANTINE,
    STAGE_RE,
    canonical_json,
    check_key,
    check_stage,
    stage_key,  # also re-exported: cddopt.study.pipeline imports it from here
)

__all__ = [
    "SCHEMA_VERSION",
    "CacheConflict",
    "CacheLookup",
    "QuarantineRecord",
    "StageCache",
    "StageInfo",
    "StageStats",
    "stage_key",
]

log = logging.getLogger(__name__)

#: Version of the on-disk entry format; entries of another version are quarantined.
SCHEMA_VERSION: int = 1

_CACHEDIR_TAG = (
    "Signature: 8a477f597d28d172789f06886806bc55\n"
    "# This file is a cache directory tag created by cddopt.\n"
    "# For information about cache directory tags see https://bford.info/cachedir/\n"
)


# =========================================================================== the cache
@dataclass(slots=True)
class StageStats:
    """Per-stage counters of one :class:`StageCache` object (this process only)."""

    hits: int = 0
    misses: int = 0
    quarantined: int = 0
    writes: int = 0


@dataclass(frozen=True, slots=True)
class StageInfo:
    """What is stored for one stage (see :meth:`StageCache.info`)."""

    entries: int
    bytes: int
    temp_files: int
    quarantined: int


@dataclass(frozen=True, slots=True)
class QuarantineRecord:
    """A corrupt entry found on read and moved aside."""

    stage: str
    key: str
    reason: str
    moved_to: Path | None


@dataclass(frozen=True, slots=True)
class CacheLookup:
    """Result of :meth:`StageCache.lookup`.

    Attributes
    ----------
    status : {"hit", "miss", "corrupt"}
        ``"corrupt"``: an entry existed but was unusable; it was quarantined.
    payload : dict or None
        The payload on a hit.
    reason : str or None
        Why a corrupt entry was rejected (e.g. ``"checksum mismatch"``).
    """

    status: Literal["hit", "miss", "corrupt"]
    payload: dict[str, Any] | None = None
    reason: str | None = None

    @property
    def hit(self) -> bool:
        """True on a hit."""
        return self.status == "hit"


class _Corrupt(Exception):
    pass


@dataclass
class StageCache:
    """HDF5 stage cache rooted at a directory (created on first write).

    Parameters
    ----------
    root : path-like
        The cache directory.
    durable : bool
        ``fsync`` each entry and its folder before/after publishing (survives
        power loss, not only killed processes).  Default True.

    Attributes
    ----------
    stats : dict of str to StageStats
        Hits, misses, quarantined entries and writes per stage, counted by this
        object.
    quarantined : list of QuarantineRecord
        Every corrupt entry this object moved aside, for the run summary.

    Examples
    --------
    >>> import tempfile
    >>> import numpy as np
    >>> cache = StageCache(tempfile.mkdtemp())
    >>> calls = []
    >>> def compute():
    ...     calls.append(1)
    ...     return {"freq": np.array([1.0, 6.3])}
    >>> p, hit = cache.get_or_compute("fem", 1, {"radius": 0.012}, compute)
    >>> p2, hit2 = cache.get_or_compute("fem", 1, {"radius": 0.012}, compute)
    >>> hit, hit2, len(calls), cache.stats["fem"].hits
    (False, True, 1, 1)
    """

    root: Path
    durable: bool = True
    stats: dict[str, StageStats] = field(default_factory=dict, init=False)
    quarantined: list[QuarantineRecord] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    # ------------------------------------------------------------------ paths
    def entry_path(self, stage: str, key: str) -> Path:
        """Path of the entry file ``root/<stage>/<key[:2]>/<key>.h5``."""
        check_stage(stage)
        check_key(key)
        return self.root / stage / key[:2] / f"{key}.h5"

    def _stat(self, stage: str) -> StageStats:
        return self.stats.setdefault(stage, StageStats())

    # ------------------------------------------------------------------ reading
    def contains(self, stage: str, key: str) -> bool:
        """Whether a published entry file exists (not verified; see :meth:`lookup`)."""
        return self.entry_path(stage, key).is_file()

    def lookup(self, stage: str, key: str, version: int | None = None,
               validate: Callable[[dict[str, Any]], Any] | None = None) -> CacheLookup:
        """Read an entry, verifying it; quarantine it if it is corrupt.

        Before any data is read, the sizes the file declares for its datasets are
        bounded by the file's own size (entries are written uncompressed, so a
        dataset cannot hold more bytes than the file): a small file declaring a
        huge dataset is corrupt, not read.

        Parameters
        ----------
        stage, key : str
            Stage name and :func:`stage_key`.
        version : int, optional
            Expected stage version; an entry of another version is corrupt.
        validate : callable, optional
            ``validate(payload)`` raises if the payload is not the structure the
            stage writes (keys, shapes, dtypes); such an entry is corrupt too.

        Returns
        -------
        CacheLookup
            ``status`` is ``"hit"``, ``"miss"`` or ``"corrupt"`` (a corrupt entry
            has been moved to ``quarantine/`` and counts as a miss).
        """
        path = self.entry_path(stage, key)
        st = self._stat(stage)
        try:
            if not fsio.check_folder(path.parent, self.root):  # no symlinked stage folder
                st.misses += 1
                return CacheLookup("miss")
            ident = os.lstat(path)
        except FileNotFoundError:
            st.misses += 1
            return CacheLookup("miss")
        except OSError as exc:
            st.misses += 1
            log.warning("cache entry %s cannot be accessed: %s", path, exc)
            return CacheLookup("miss")
        try:
            payload = self._read_entry(path, stage, key, version, validate)
        except _Corrupt as exc:
            reason = str(exc)
            moved = self._quarantine(path, stage, key, reason, ident)
            st.misses += 1
            st.quarantined += 1
            self.quarantined.append(QuarantineRecord(stage, key, reason, moved))
            log.warning(
                "corrupt cache entry %s (%s); %s, will recompute",
                path,
                reason,
                f"moved to {moved}" if moved else "could not move it aside",
            )
            return CacheLookup("corrupt", reason=reason)
        st.hits += 1
        return CacheLookup("hit", payload=payload)

    def get(self, stage: str, key: str, version: int | None = None) -> dict[str, Any] | None:
        """The payload of a valid entry, or None (missing or corrupt → quarantined)."""
        return self.lookup(stage, key, version).payload

    def _read_entry(
        self, path: Path, stage: str, key: str, version: int | None,
        validate: Callable[[dict[str, Any]], Any] | None = None,
    ) -> dict[str, Any]:
        try:
            with open_untrusted(path) as f:  # no FIFO, link or oversized dataset is read
                attrs = f.attrs
                schema = _as_int(attrs.get("schema_version"))
                if schema != SCHEMA_VERSION:
                    raise _Corrupt(f"schema version {schema}, expected {SCHEMA_VERSION}")
                if _as_str(attrs.get("stage")) != stage or _as_str(attrs.get("key")) != key:
                    raise _Corrupt("stage or key attribute does not match the file name")
                stored_version = _as_int(attrs.get("stage_version"))
                if version is not None and stored_version != int(version):
                    raise _Corrupt(f"stage version {stored_version}, expected {version}")
                expected = _as_str(attrs.get("payload_sha256"))
                payload = read_payload(f["payload"])
        except _Corrupt:
            raise
        except UntrustedFile as exc:
            raise _Corrupt(str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - anything unreadable is corrupt
            raise _Corrupt(f"unreadable ({type(exc).__name__}: {_short(exc)})") from None
        try:
            actual = payload_digest(payload)
        except (TypeError, ValueError) as exc:
            raise _Corrupt(f"undecodable payload ({_short(exc)})") from None
        if actual != expected:
            raise _Corrupt("checksum mismatch")
        if validate is not None:
            try:
                validate(payload)
            except Exception as exc:  # noqa: BLE001 - any failure: not what the stage writes
                raise _Corrupt(f"not the structure stage {stage!r} writes "
                               f"({type(exc).__name__}: {_short(exc)})") from None
        return payload

    def _quarantine(
        self, path: Path, stage: str, key: str, reason: str, ident: os.stat_result
    ) -> Path | None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        dest_dir = self.root / QUARANTINE / stage
        dest = dest_dir / f"{key}.{stamp}.{os.getpid()}.h5"
        try:
            now = os.lstat(path)
            if (now.st_ino, now.st_dev, now.st_mtime_ns) != (
                ident.st_ino,
                ident.st_dev,
                ident.st_mtime_ns,
            ):
                return None  # another process replaced it meanwhile; leave the new one
            fsio.make_folder(dest_dir, self.root)  # never through a planted symlink
            os.replace(path, dest)
        except OSError:
            return None
        try:
            fsio.atomic_write(dest.with_suffix(".reason.txt"),
                              f"stage: {stage}\nkey: {key}\nreason: {reason}\nfound: {stamp}\n",
                              durable=False)
        except OSError:
            pass
        return dest

    # ------------------------------------------------------------------ writing
    def put(
        self,
        stage: str,
        key: str,
        payload: Mapping[str, Any],
        *,
        version: int,
        meta: Mapping[str, Any] | None = None,
    ) -> Path:
        """Store a payload atomically.

        Parameters
        ----------
        stage, key : str
            Stage name and :func:`stage_key`.
        payload : dict
            What to store (see the module docstring for allowed values).
        version : int
            The stage version (stored and checked on read).
        meta : dict, optional
            JSON-able provenance stored as the ``meta`` attribute.

        Returns
        -------
        Path
            The published entry file.

        Raises
        ------
        TypeError, ValueError
            The payload holds a value that cannot be stored (nothing written).
        CacheError
            The entry could not be written (read-only or full directory, ...);
            the temporary file is removed and existing entries are untouched.
        """
        path = self.entry_path(stage, key)
        digest = payload_digest(payload)  # validates the payload before touching disk
        attrs = {
            "schema_version": SCHEMA_VERSION,
            "stage": stage,
            "stage_version": int(version),
            "key": key,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds"),
            "cddopt_version": _cddopt_version(),
            "meta": json.dumps(dict(meta or {}), sort_keys=True, default=str),
            "payload_sha256": digest,
        }
        try:
            self._ensure_root()
            fsio.make_folder(path.parent, self.root)  # real folders inside the cache only
        except fsio.OutputRefused as exc:
            raise CacheError(str(exc)) from None
        except OSError as exc:
            raise _cache_error(f"cannot create cache folder {path.parent}", exc) from None
        image = _entry_image(attrs, payload)
        try:
            fsio.atomic_write(path, image, durable=self.durable, exclusive=True)
        except FileExistsError:
            # another writer published this key first (first writer wins): it must
            # hold the same payload, or a stage is not deterministic
            self._check_same(path, stage, key, version, digest, image)
        except (OSError, RuntimeError) as exc:
            raise _cache_error(f"cannot write cache entry {path}", exc) from None
        self._stat(stage).writes += 1
        fsio.remove_dead_temps(path.parent, path.name)
        return path

    def _check_same(self, path: Path, stage: str, key: str, version: int, digest: str,
                    image: bytes) -> None:
        """The entry at ``path`` appeared while we computed it: keep it if it holds the
        payload we computed, replace it if it is unreadable, else raise
        :class:`CacheConflict` (two payloads for one key)."""
        try:
            self._read_entry(path, stage, key, version)
        except _Corrupt:
            try:
                fsio.atomic_write(path, image, durable=self.durable)
            except (OSError, RuntimeError) as exc:
                raise _cache_error(f"cannot write cache entry {path}", exc) from None
            return
        with open_untrusted(path) as f:
            stored = _as_str(f.attrs.get("payload_sha256"))
        if stored != digest:
            raise CacheConflict(
                f"cache entry {path} already holds a different result for this key "
                f"(sha256 {stored[:12] if stored else '?'}… against {digest[:12]}… computed "
                f"here): stage {stage!r} did not give the same answer twice; the stored one "
                "is kept and used")

    def get_or_compute(
        self,
        stage: str,
        version: int,
        inputs: Mapping[str, Any],
        compute: Callable[[], Mapping[str, Any]],
        *,
        meta: Mapping[str, Any] | None = None,
        on_store_error: Callable[[CacheError], None] | None = None,
        validate: Callable[[dict[str, Any]], Any] | None = None,
    ) -> tuple[dict[str, Any], bool]:
        """Return the cached payload for these inputs, computing it on a miss.

        Parameters
        ----------
        stage : str
            Stage name.
        version : int
            Stage version (part of the key).
        inputs : mapping
            Exactly the inputs the stage depends on (hashed by :func:`stage_key`).
        compute : callable
            ``compute() -> payload``; called only on a miss (or a corrupt entry).
        meta : dict, optional
            Extra provenance stored with the entry.  The canonical inputs are
            stored too (``meta["inputs"]``) when shorter than 64 kB.
        on_store_error : callable, optional
            Called with the :class:`CacheError` when the computed payload cannot
            be stored (read-only or full cache); the payload is then returned
            anyway, so a computed result is not lost.  Without it the error is
            raised.  When the entry was published meanwhile by another process with
            a different payload (:class:`CacheConflict`), the stored payload is
            returned, so that every process uses one answer per key.
        validate : callable, optional
            Structure check of a stored payload (see :meth:`lookup`).

        Returns
        -------
        payload : dict
        hit : bool
            False when ``compute`` was called.  Corrupt entries that were
            recomputed are listed in :attr:`quarantined`.

        Raises
        ------
        CacheError
            The computed payload could not be stored (and no ``on_store_error``).
        """
        key = stage_key(stage, version, inputs)
        found = self.lookup(stage, key, version, validate)
        if found.payload is not None:
            return found.payload, True
        payload = compute()
        if not isinstance(payload, Mapping):
            raise TypeError(f"compute() for stage {stage!r} must return a dict payload")
        info = dict(meta or {})
        text = canonical_json(inputs)
        if len(text) < 65536:
            info.setdefault("inputs", text)
        try:
            self.put(stage, key, payload, version=version, meta=info)
        except CacheConflict as exc:
            # every process must see one answer per key: use the stored one
            if on_store_error is None:
                raise
            on_store_error(exc)
            stored = self.lookup(stage, key, version).payload
            return (stored if stored is not None else dict(payload)), False
        except CacheError as exc:
            if on_store_error is None:
                raise
            on_store_error(exc)
        return dict(payload), False

    # ------------------------------------------------------------------ housekeeping
    def _ensure_root(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tag = self.root / "CACHEDIR.TAG"
        if not tag.exists():
            try:
                fsio.atomic_write(tag, _CACHEDIR_TAG, durable=False)
            except OSError:
                pass

    def stages(self) -> list[str]:
        """Names of the stages with a folder in the cache."""
        if not self.root.is_dir():
            return []
        return sorted(
            p.name
            for p in self.root.iterdir()
            if _real_dir(p) and p.name != QUARANTINE and STAGE_RE.match(p.name)
        )

    def _entry_folders(self, stage: str) -> Iterator[Path]:
        """The ``<root>/<stage>/<xx>/`` folders of one stage, in order."""
        base = self.root / stage
        if not _real_dir(base):  # a symlink planted there is never walked
            return
        for sub in sorted(base.iterdir()):
            if _real_dir(sub) and re.fullmatch(r"[0-9a-f]{2}", sub.name):
                yield sub

    def _stage_files(self, stage: str) -> Iterator[Path]:
        """Every file in the entry folders of one stage, in order."""
        for sub in self._entry_folders(stage):
            yield from sorted(sub.iterdir())

    def info(self) -> dict[str, StageInfo]:
        """Number and total size of entries, temp files and quarantined entries per stage."""
        out: dict[str, StageInfo] = {}
        qroot = self.root / QUARANTINE
        names = set(self.stages())
        if _real_dir(qroot):
            names |= {p.name for p in qroot.iterdir() if _real_dir(p)}
        for stage in sorted(names):
            entries = size = temps = 0
            for p in self._stage_files(stage):
                if _is_entry_name(p.name):
                    entries += 1
                    try:
                        size += p.stat().st_size
                    except OSError:
                        pass
                elif fsio.is_temp_file(p.name):
                    temps += 1
            qdir = qroot / stage
            quarantined = len(list(qdir.glob("*.h5"))) if _real_dir(qdir) else 0
            out[stage] = StageInfo(entries, size, temps, quarantined)
        return out

    def sweep_temp(self, max_age: float = 3600.0) -> int:
        """Remove temporary files left by killed writers.

        A temp file is removed when its writer (same host) is no longer running,
        or when it is older than ``max_age`` seconds.

        Returns
        -------
        int
            Number of files removed.

        Raises
        ------
        CacheError
            A temporary file could not be removed.
        """
        removed = 0
        for stage in self.stages():
            for folder in self._entry_folders(stage):
                removed += fsio.remove_dead_temps(folder, max_age=max_age,
                                                  on_error=_temp_not_removed)
        return removed

    def remove_dead_temps(self) -> int:
        """Remove, best effort, the temporary files of dead writers in every entry and
        quarantine folder (``<root>/*/*/``): what the workers of an interrupted run left.

        Returns
        -------
        int
            Number of files removed.
        """
        return sum(fsio.remove_dead_temps(folder) for folder in self.root.glob("*/*/")
                   if _real_dir(folder.parent) and _real_dir(folder))

    def clear(self, stage: str | None = None) -> int:
        """Delete the entries of one stage, or of every stage and the quarantine.

        Only files the cache itself creates are removed (entries, temp files of
        dead writers, quarantined entries and their reasons), then the folders left
        empty; a live writer's temp file is its own: it publishes it, or removes it.

        Returns
        -------
        int
            Number of entries removed (temporary and quarantined files not counted).

        Raises
        ------
        CacheError
            A file could not be removed.
        """
        stages = [stage] if stage is not None else self.stages()
        if stage is not None:
            check_stage(stage)
        removed = 0
        qroot = self.root / QUARANTINE
        try:
            for s in stages:
                removed += self._clear_entries(s)
                if stage is not None:
                    _remove_quarantined(qroot / s)
                _rmdir_empty(self.root / s)
            if stage is None and _real_dir(qroot):
                for qdir in qroot.iterdir():
                    _remove_quarantined(qdir)
            _rmdir_empty(qroot)
        except OSError as exc:
            raise _cache_error(f"cannot clear cache {self.root}", exc) from None
        return removed

    def _clear_entries(self, stage: str) -> int:
        """Remove the entries of one stage and its dead writers' temp files; count entries."""
        removed = 0
        for folder in self._entry_folders(stage):
            for p in sorted(folder.iterdir()):
                if _is_entry_name(p.name):
                    p.unlink(missing_ok=True)
                    removed += 1
            fsio.remove_dead_temps(folder, on_error=_reraise)
        return removed


# =========================================================================== helpers
def _entry_image(attrs: Mapping[str, Any], payload: Mapping[str, Any]) -> bytes:
    """The bytes of an entry file: root attributes ``attrs``, the payload in ``/payload``.

    Built in memory: HDF5 never writes to disk itself (see
    :func:`~cddopt.study.h5codec.h5_file_image`).
    """
    def fill(f: h5py.File) -> None:
        for name, value in attrs.items():
            f.attrs[name] = value
        write_payload(f.create_group("payload", track_order=True), payload)

    return h5_file_image(fill)


def _is_entry_name(name: str) -> bool:
    """Whether a file name is a published entry's (``<key>.h5``)."""
    return name.endswith(".h5") and KEY_RE.match(name[:-3]) is not None


def _real_dir(path: Path) -> bool:
    """A folder, not a symlink to one (nothing planted in the cache leads outside it)."""
    return path.is_dir() and not path.is_symlink()


def _remove_quarantined(qdir: Path) -> None:
    """Remove the quarantined entries and their reasons in ``qdir`` (if it is a folder)."""
    if _real_dir(qdir):
        for p in qdir.iterdir():
            if p.suffix in (".h5", ".txt"):
                p.unlink(missing_ok=True)


def _reraise(path: Path, exc: OSError) -> None:
    """``on_error`` of :func:`cddopt.study.fsio.remove_dead_temps`: raise the error."""
    raise exc


def _temp_not_removed(path: Path, exc: OSError) -> None:
    """``on_error`` of the sweep: a :class:`CacheError` naming the file."""
    raise _cache_error(f"cannot remove temporary file {path}", exc) from None


def _as_int(value: Any) -> int | None:
    try:
        return None if value is None else int(value)
    except (TypeError, ValueError):
        return None


def _as_str(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return None if value is None else str(value)


def _short(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text[:limit]


def _cache_error(what: str, exc: BaseException) -> CacheError:
    code = getattr(exc, "errno", None)
    hint = ""
    if code in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = " (the cache directory is not writable)"
    elif code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        hint = " (the disk or quota is full)"
    elif "No space" in str(exc) or "File too large" in str(exc):
        hint = " (the disk or quota is full)"
    err = CacheError(f"{what}: {type(exc).__name__}: {_short(exc)}{hint}")
    err.errno = code  # type: ignore[misc]
    return err

def _rmdir_empty(path: Path) -> None:
    if not path.is_dir():
        return
    for sub in sorted(path.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if sub.is_dir():
            try:
                sub.rmdir()
            except OSError:
                pass
    try:
        path.rmdir()
    except OSError:
        pass


def _cddopt_version() -> str:
    try:
        from cddopt import __version__
    except ImportError:  # pragma: no cover
        return "unknown"
    return str(__version__)
