"""Exceptions of the orchestration layer.

Both derive from :class:`cddopt.errors.CddoptError`, so the CLI's single error
handler catches them and prints the message without a traceback.
"""

from __future__ import annotations

from cddopt.errors import CddoptError


class StudyFileError(CddoptError, ValueError):
    """A study file could not be read, parsed or validated.

    The message starts with ``path:line:col:`` (1-based line and column) when the
    position is known, otherwise with ``path:``.  A validation error with several
    problems lists one ``path:line:col: field: message`` line per problem.
    """


class CacheError(CddoptError, OSError):
    """The stage cache could not be written (read-only or full directory, ...).

    Raised only after any partial temporary file has been removed, so nothing
    already stored in the cache is lost or damaged.
    """


class CacheConflict(CacheError):
    """A cache entry holds a different payload than the one computed for its key.

    Stage results are deterministic (the same inputs give the same bits wherever
    they are computed), so this means a stage broke that contract; the entry
    stored first is kept, and every process uses it.
    """
