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
