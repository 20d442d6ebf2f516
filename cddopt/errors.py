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


def closest_names(word: str, choices, *, n: int = 1, cutoff: float = 0.6) -> list[str]:
    """Up to ``n`` of ``choices`` closest to a mistyped ``word``, best first.

    ``cutoff`` is :func:`difflib.get_close_matches`' similarity ratio in [0, 1]; 0.6 (its
    default) suggests a name only for a plausible typo, 0.5 also for a shorter name.

    Examples
    --------
    >>> closest_names("n_elments", ["n_elements", "theory"])
    ['n_elements']
    """
    import difflib

    return difflib.get_close_matches(word, list(choices), n=n, cutoff=cutoff)


def did_you_mean(word: str, choices, *, cutoff: float = 0.6) -> str:
    """``"did you mean 'x'?"`` for the closest of ``choices`` to ``word``, or ``""``.

    Examples
    --------
    >>> did_you_mean("n_elments", ["n_elements", "theory"])
    "did you mean 'n_elements'?"
    >>> did_you_mean("zzz", ["n_elements"])
    ''
    """
    close = closest_names(word, choices, n=1, cutoff=cutoff)
    return f"did you mean {close[0]!r}?" if close else ""
