"""Project exceptions.

Every error the user can cause derives from :class:`CddoptError`, so the CLI can
catch exactly these and print a one-line message instead of a traceback.
"""

from __future__ import annotations


class CddoptError(Exception):
    """Base class of every error cddopt raises on purpose."""


class ParameterError(CddoptError, ValueError):
    """A physical or numerical parameter is outside its allowed range."""


class ModelError(CddoptError, RuntimeError):
    """A model could not be built or analysed (e.g. pole/zero tracking failed)."""
