"""The studies shipped with cddopt (the repository's ``configs/`` folder, installed as the
package data ``cddopt.configs``): their names, their files, and how a study argument or
an ``extends:`` names one.

``cddopt run paper`` runs the shipped ``paper`` study from any folder; a study file
that says ``extends: paper`` changes only what it sets (:func:`cddopt.study.loader.
load_extended`).  A name is a shipped study; anything with a ``/`` or ending in
``.yaml``/``.yml`` is a path (relative to the file that names it).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from cddopt.errors import did_you_mean
from cddopt.study.errors import StudyFileError

__all__ = ["is_path", "resolve_extends", "shipped_names", "shipped_study", "study_argument"]

_SUFFIXES = (".yaml", ".yml")


def _folder() -> Path:
    """The installed ``configs/`` folder (``cddopt.configs``; in an editable install the
    repository's configs/)."""
    return Path(str(resources.files("cddopt.configs")))


def shipped_names() -> list[str]:
    """The names of the shipped studies, sorted (``paper``, ``design-space``, ...)."""
    return sorted(p.stem for p in _folder().glob("*.yaml"))


def is_path(ref: str) -> bool:
    """Whether a study reference is a path (has a ``/`` or a YAML suffix), not a name."""
    return "/" in ref or "\\" in ref or ref.endswith(_SUFFIXES)


def shipped_study(name: str) -> Path:
    """The file of the shipped study ``name``.

    Raises
    ------
    StudyFileError
        No shipped study has that name (the names, or a did-you-mean).
    """
    names = shipped_names()
    if name not in names:
        hint = did_you_mean(name, names)
        raise StudyFileError(f"no shipped study named {name!r} "
                             f"({hint or 'shipped: ' + ', '.join(names)})")
    return _folder() / f"{name}.yaml"


def resolve_extends(ref: str, folder: Path) -> Path:
    """The file an ``extends: REF`` names: a shipped study, or a path relative to
    ``folder`` (the folder of the file that says it)."""
    if not is_path(ref):
        return shipped_study(ref)
    p = Path(ref).expanduser()
    p = p if p.is_absolute() else folder / p
    if not p.is_file():
        raise StudyFileError(f"{ref!r}: no such study file ({p})")
    return p


def study_argument(arg: Path) -> Path:
    """The study file of a command's STUDY argument: the file, if it exists or the
    argument is a path (reading it then says why it cannot); else the shipped study of
    that name (``cddopt run paper``).

    Raises
    ------
    StudyFileError
        Neither a file nor a shipped study (the shipped names, or a did-you-mean).
    """
    if arg.exists() or is_path(str(arg)):
        return arg
    try:
        return shipped_study(str(arg))
    except StudyFileError as exc:
        raise StudyFileError(f"{arg}: no such file, and {exc}") from None
