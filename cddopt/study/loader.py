"""Safe loading of study files (YAML 1.2) with the position of every key.

A study file is parsed with ruamel.yaml's pure-Python YAML 1.2 parser and a
composer that refuses everything a hand-written study file has no use for and a
hostile one could abuse:

- explicit tags (``!!python/object/apply:os.system``, ``!foo``, ``!!str``, ``!``),
- anchors and aliases (``&a`` / ``*a``) — rejected at the first one, so an
  exponential "billion laughs" file is refused while it is being parsed, before
  anything is expanded,
- ``%YAML`` / ``%TAG`` directives, merge keys ``<<``, several documents,
- files larger than :data:`MAX_FILE_BYTES` (256 KiB), text that is not UTF-8, nesting
  deeper than :data:`MAX_DEPTH`, non-string mapping keys, duplicate keys, and a
  top level that is not a mapping.

Every refusal is a :class:`~cddopt.study.errors.StudyFileError` whose message
starts with ``path:line:col:`` (1-based) where the position is known.

The result is plain Python (``dict``/``list``/``str``/``int``/``float``/
``bool``/``None``) plus a :class:`Locations` table mapping a data path such as
``("radii", 2)`` or ``("fem", "n_elements")`` to its line and column, which
:func:`format_validation_error` uses to point pydantic errors at the file.

Examples
--------
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "s.yaml"
>>> _ = p.write_text("fem:\\n  n_elements: 12\\nradii: [0.01, 1e-3]\\n")
>>> doc = load_yaml(p)
>>> doc.data
{'fem': {'n_elements': 12}, 'radii': [0.01, 0.001]}
>>> doc.where(("fem", "n_elements")).endswith("s.yaml:2:3")
True
"""

from __future__ import annotations

import io
import os
import stat
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from ruamel.yaml import YAML
from ruamel.yaml.composer import Composer
from ruamel.yaml.error import MarkedYAMLError, YAMLError
from ruamel.yaml.events import (
    AliasEvent,
    DocumentStartEvent,
    MappingStartEvent,
    ScalarEvent,
    SequenceStartEvent,
)
from ruamel.yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from cddopt.errors import did_you_mean
from cddopt.study.errors import StudyFileError

__all__ = [
    "EXTENDS_KEY",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "Locations",
    "LoadedYAML",
    "deep_merge",
    "format_validation_error",
    "load_extended",
    "load_model",
    "load_yaml",
    "load_yaml_text",
    "validate_model",
]

#: Largest study file accepted, in bytes (256 KiB).  A real study file is a few kB;
#: the pure-Python parser needs about 6 µs per byte of dense YAML (measured: 4 s for
#: 0.67 MiB of numbers), so the cap bounds the worst case to about 1.5 s.
MAX_FILE_BYTES: int = 256 * 1024

#: Deepest nesting of mappings/sequences accepted.
MAX_DEPTH: int = 64

#: A data path: mapping keys (str) and sequence indices (int) from the root.
DataPath = tuple[str | int, ...]

_M = TypeVar("_M")

_TAG_PREFIX = "tag:yaml.org,2002:"


# --------------------------------------------------------------------------- positions
@dataclass(frozen=True, slots=True)
class Locations:
    """Line/column (1-based) of every mapping key and sequence item of a file.

    Parameters
    ----------
    source : str
        The file name used in messages.
    positions : dict of tuple to (int, int)
        ``positions[path] = (line, col)``; ``path = ()`` is the top-level mapping.
    """

    source: str
    positions: dict[DataPath, tuple[int, int]] = field(default_factory=dict)
    #: The file that set each path, when it is not ``source`` (a study that ``extends``
    #: another: a value inherited from the base points at the base's file).
    sources: dict[DataPath, str] = field(default_factory=dict)

    def known(self, path: Sequence[Any]) -> DataPath | None:
        """The longest prefix of ``path`` whose position is known (``None``: not even
        the root)."""
        p = tuple(path)
        while p not in self.positions:
            if not p:
                return None
            p = p[:-1]
        return p

    def source_of(self, path: Sequence[Any]) -> str:
        """The file that set ``path`` (or its longest known prefix)."""
        p = self.known(path)
        return self.source if p is None else self.sources.get(p, self.source)

    def position(self, path: Sequence[Any]) -> tuple[int, int] | None:
        """Position of ``path`` or of its longest known prefix.

        Parameters
        ----------
        path : sequence of str or int
            A data path; unknown trailing elements (e.g. the name of a missing
            field, or pydantic's union-member tags) fall back to the parent.

        Returns
        -------
        (int, int) or None
            1-based line and column, ``None`` if not even the root is known.
        """
        p = self.known(path)
        return None if p is None else self.positions[p]

    def where(self, path: Sequence[Any] = ()) -> str:
        """``"file:line:col"`` of ``path`` in the file that set it (or ``"source"``)."""
        p = self.known(path)
        if p is None:
            return self.source
        line, col = self.positions[p]
        return f"{self.sources.get(p, self.source)}:{line}:{col}"


@dataclass(frozen=True, slots=True)
class LoadedYAML:
    """A loaded study file: plain data and the position of each of its parts.

    Attributes
    ----------
    data : dict
        The top-level mapping, converted to plain Python.
    locations : Locations
        Positions of every key and sequence item.
    """

    data: dict[str, Any]
    locations: Locations

    @property
    def source(self) -> str:
        """The file name used in messages."""
        return self.locations.source

    def where(self, path: Sequence[Any] = ()) -> str:
        """``"source:line:col"`` of a data path, see :meth:`Locations.where`."""
        return self.locations.where(path)

    def error(self, path: Sequence[Any], message: str) -> StudyFileError:
        """A located error for a check made after validation.

        Parameters
        ----------
        path : sequence of str or int
            Data path of the offending value, e.g. ``("trajectories", "pulses",
            "duration")`` or ``("radii", 2)``.
        message : str
            What is wrong, e.g. ``"leaves the fitted length range [0.33, 0.53] m"``.

        Returns
        -------
        StudyFileError
            ``"source:line:col: dotted.path: message"`` (raise it).

        Examples
        --------
        >>> doc = load_yaml_text("radii: [0.01, -0.02]\\n", "s.yaml")
        >>> str(doc.error(("radii", 1), "radius must be > 0 m, got -0.02"))
        's.yaml:1:15: radii[1]: radius must be > 0 m, got -0.02'
        """
        return StudyFileError(f"{self.where(path)}: {_dotted(tuple(path))}: {message}")


def _error(source: str, mark: Any, message: str) -> StudyFileError:
    if mark is not None and getattr(mark, "line", None) is not None:
        return StudyFileError(f"{source}:{mark.line + 1}:{mark.column + 1}: {message}")
    return StudyFileError(f"{source}: {message}")


def _line_col(text: str, index: int) -> tuple[int, int]:
    line = text.count("\n", 0, index) + 1
    col = index - (text.rfind("\n", 0, index) + 1) + 1
    return line, col


# --------------------------------------------------------------------------- composer
class _Refused(Exception):
    """Internal: a construct the study loader does not accept."""

    def __init__(self, message: str, mark: Any) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _StrictComposer(Composer):  # type: ignore[misc]
    """ruamel composer that refuses aliases, anchors, tags and directives.

    The checks run on the parser's events before any node is built, so an
    alias bomb stops at its first ``*alias`` (or ``&anchor``) in O(size of the
    text read so far).
    """

    def compose_document(self) -> Any:
        event = self.parser.peek_event()
        if isinstance(event, DocumentStartEvent) and (event.version or event.tags):
            raise _Refused("YAML directives (%YAML, %TAG) are not allowed", event.start_mark)
        return super().compose_document()

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.parser.peek_event()
        if isinstance(event, AliasEvent):
            raise _Refused(
                f"aliases are not allowed (found *{event.anchor}); write the value out",
                event.start_mark,
            )
        if isinstance(event, (ScalarEvent, SequenceStartEvent, MappingStartEvent)):
            if event.anchor is not None:
                raise _Refused(
                    f"anchors are not allowed (found &{event.anchor}); write the value out",
                    event.start_mark,
                )
            tag = getattr(event, "ctag", None)
            if tag is None:
                tag = getattr(event, "tag", None)
            if tag is not None:
                raise _Refused(f"tags are not allowed (found {tag!s})", event.start_mark)
        if self.depth >= MAX_DEPTH:
            raise _Refused(f"nesting deeper than {MAX_DEPTH} levels", event.start_mark)
        return super().compose_node(parent, index)


def _make_yaml() -> YAML:
    yaml = YAML(typ="safe", pure=True)
    yaml.version = (1, 2)
    yaml.Composer = _StrictComposer
    return yaml


# --------------------------------------------------------------------------- conversion
class _Converter:
    """Node tree → plain Python, recording the position of keys and items."""

    def __init__(self, yaml: YAML, source: str) -> None:
        self._constructor = yaml.constructor
        self._source = source
        self.positions: dict[DataPath, tuple[int, int]] = {}

    def _pos(self, node: Node) -> tuple[int, int]:
        return node.start_mark.line + 1, node.start_mark.column + 1

    def scalar(self, node: ScalarNode) -> Any:
        tag = str(node.tag)
        name = tag[len(_TAG_PREFIX):] if tag.startswith(_TAG_PREFIX) else tag
        if name == "str":
            return str(node.value)
        if name in ("int", "float", "bool", "null"):
            try:
                value = self._constructor.construct_object(node, deep=True)
            except (YAMLError, ValueError, OverflowError, ArithmeticError) as exc:
                raise _Refused(f"bad {name} value: {_one_line(exc)}", node.start_mark) from None
            if name == "int" and isinstance(value, int) and value.bit_length() > 64:
                raise _Refused(
                    "integer out of range (more than 64 bits); quote it if it is a name",
                    node.start_mark,
                )
            return value
        if name == "timestamp":
            # Dates have no meaning in a study file; keep the text as written.
            return str(node.value)
        if name == "merge":
            raise _Refused("merge keys (<<) are not allowed", node.start_mark)
        raise _Refused(f"unsupported scalar type {tag}", node.start_mark)

    def convert(self, node: Node, path: DataPath) -> Any:
        if isinstance(node, ScalarNode):
            return self.scalar(node)
        if isinstance(node, SequenceNode):
            out_list: list[Any] = []
            for i, item in enumerate(node.value):
                self.positions[(*path, i)] = self._pos(item)
                out_list.append(self.convert(item, (*path, i)))
            return out_list
        if isinstance(node, MappingNode):
            out: dict[str, Any] = {}
            first: dict[str, tuple[int, int]] = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, ScalarNode):
                    raise _Refused("a mapping key must be a plain string", key_node.start_mark)
                key = self.scalar(key_node)
                if not isinstance(key, str):
                    raise _Refused(
                        f"mapping key {key_node.value!r} must be a string "
                        f"(it reads as {type(key).__name__}; quote it)",
                        key_node.start_mark,
                    )
                if key in first:
                    line, col = first[key]
                    raise _Refused(
                        f"duplicate key {key!r} (first defined at line {line}, column {col})",
                        key_node.start_mark,
                    )
                first[key] = self._pos(key_node)
                self.positions[(*path, key)] = self._pos(key_node)
                out[key] = self.convert(value_node, (*path, key))
            return out
        raise _Refused(f"unsupported YAML node {type(node).__name__}", node.start_mark)


# --------------------------------------------------------------------------- loading
def load_yaml_text(text: str, source: str = "<string>") -> LoadedYAML:
    """Parse YAML text into plain Python with positions.

    Parameters
    ----------
    text : str
        The document (one YAML 1.2 document whose top level is a mapping).
    source : str
        Name used in messages (normally the file path).

    Returns
    -------
    LoadedYAML

    Raises
    ------
    StudyFileError
        On any syntax error or refused construct (see the module docstring),
        with ``source:line:col:`` where known.
    """
    if len(text) > MAX_FILE_BYTES:
        raise StudyFileError(
            f"{source}: text larger than {MAX_FILE_BYTES // 1024} KiB; a study file is a few kB"
        )
    if "\ufeff" in text[1:]:
        idx = text.index("\ufeff", 1)
        line, col = _line_col(text, idx)
        raise StudyFileError(f"{source}:{line}:{col}: byte-order mark inside the file")
    yaml = _make_yaml()
    try:
        node = yaml.compose(io.StringIO(text))
    except _Refused as exc:
        raise _error(source, exc.mark, exc.message) from None
    except MarkedYAMLError as exc:
        mark = exc.problem_mark if exc.problem_mark is not None else exc.context_mark
        problem = exc.problem or exc.context or "YAML syntax error"
        if exc.context and exc.problem:
            problem = f"{exc.problem} ({exc.context})"
        raise _error(source, mark, f"YAML syntax error: {problem}") from None
    except YAMLError as exc:  # ReaderError (non-printable characters) and friends
        position = getattr(exc, "position", None)
        if isinstance(position, int) and 0 <= position <= len(text):
            line, col = _line_col(text, position)
            raise StudyFileError(f"{source}:{line}:{col}: {_one_line(exc)}") from None
        raise StudyFileError(f"{source}: {_one_line(exc)}") from None
    except RecursionError:
        raise StudyFileError(f"{source}: nesting too deep") from None
    if node is None:
        raise StudyFileError(f"{source}:1:1: the file is empty; expected a mapping of settings")
    if not isinstance(node, MappingNode):
        kind = "a list" if isinstance(node, SequenceNode) else "a single value"
        raise _error(source, node.start_mark, f"the top level must be a mapping, not {kind}")
    conv = _Converter(yaml, source)
    conv.positions[()] = conv._pos(node)
    try:
        data = conv.convert(node, ())
    except _Refused as exc:
        raise _error(source, exc.mark, exc.message) from None
    except (MarkedYAMLError, ValueError, OverflowError) as exc:  # scalar construction
        mark = getattr(exc, "problem_mark", None)
        raise _error(source, mark, f"bad value: {_one_line(exc)}") from None
    return LoadedYAML(data=data, locations=Locations(source, conv.positions))


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text[:300] if text else type(exc).__name__


def load_yaml(path: str | os.PathLike[str]) -> LoadedYAML:
    """Read and parse a study file safely.

    Parameters
    ----------
    path : path-like
        The YAML file.  At most :data:`MAX_FILE_BYTES` bytes, UTF-8 (a leading
        byte-order mark is accepted).

    Returns
    -------
    LoadedYAML
        ``.data`` is the top-level mapping as plain Python, ``.locations`` the
        position of every key and sequence item.

    Raises
    ------
    StudyFileError
        The file cannot be read, is too large, is not UTF-8, or is refused by
        :func:`load_yaml_text`.
    """
    p = Path(path)
    source = str(path)
    try:
        info = p.stat()
        if stat.S_ISDIR(info.st_mode):
            raise IsADirectoryError(source)
        if not stat.S_ISREG(info.st_mode):
            raise StudyFileError(f"{source}: not a regular file")
        if info.st_size > MAX_FILE_BYTES:
            raise StudyFileError(
                f"{source}: file larger than {MAX_FILE_BYTES // 1024} KiB; a study file is a few kB"
            )
        with p.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except IsADirectoryError:
        raise StudyFileError(f"{source}: is a directory, not a study file") from None
    except OSError as exc:
        raise StudyFileError(f"{source}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise StudyFileError(
            f"{source}: file larger than {MAX_FILE_BYTES // 1024} KiB; a study file is a few kB"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        start = exc.start + (3 if raw.startswith(b"\xef\xbb\xbf") else 0)
        good = raw[:start].decode("utf-8", errors="replace")
        line, col = _line_col(good, len(good))
        raise StudyFileError(
            f"{source}:{line}:{col}: not valid UTF-8 (byte 0x{raw[start]:02x} at offset {start})"
        ) from None
    return load_yaml_text(text, source)


# --------------------------------------------------------------------------- pydantic
def _unwrap_models(annotation: Any) -> list[type]:
    """pydantic model classes reachable from a field annotation (one level)."""
    from pydantic import BaseModel

    out: list[type] = []
    stack = [annotation]
    seen = 0
    while stack and seen < 50:
        seen += 1
        ann = stack.pop()
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out.append(ann)
            continue
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            stack.append(typing.get_args(ann)[0])
        elif origin in (typing.Union, types.UnionType):
            stack.extend(typing.get_args(ann))
    return out


def _container_args(annotation: Any) -> list[Any]:
    """Element annotations of list/tuple/dict/Union annotations."""
    origin = typing.get_origin(annotation)
    args = list(typing.get_args(annotation))
    if origin is typing.Annotated:
        return _container_args(args[0]) + [args[0]] if args else []
    if origin in (typing.Union, types.UnionType):
        out: list[Any] = []
        for a in args:
            out.extend(_container_args(a))
            out.append(a)
        return out
    if origin is dict or origin is Mapping:
        return args[1:2]
    if origin is tuple:
        return [a for a in args if a is not Ellipsis]
    if origin is not None:
        return args
    return []


def _models_at(model_cls: type, loc: Sequence[Any]) -> list[type]:
    """Model classes whose fields may appear at data path ``loc``."""
    from pydantic import BaseModel

    current: list[Any] = [model_cls]
    for part in loc:
        nxt: list[Any] = []
        for ann in current:
            for m in _unwrap_models(ann):
                if isinstance(part, str):
                    for name, info in m.model_fields.items():
                        if part in (name, info.alias, info.validation_alias):
                            nxt.append(info.annotation)
            if isinstance(part, int) or not (isinstance(ann, type) and issubclass(ann, BaseModel)):
                nxt.extend(_container_args(ann))
        current = nxt
        if not current:
            return []
    models: list[type] = []
    for ann in current:
        models.extend(_unwrap_models(ann))
    return models


def _allowed_names(models: Iterable[type]) -> list[str]:
    names: list[str] = []
    for m in models:
        for name, info in m.model_fields.items():
            alias = info.alias if isinstance(info.alias, str) else None
            names.append(alias or name)
    return sorted(set(names))


def _data_loc(data: Any, loc: Sequence[Any]) -> tuple[tuple[Any, ...], bool]:
    """Keep the parts of a pydantic ``loc`` that index the data.

    Returns the cleaned path and whether its last element exists in ``data``.
    Parts that do not index the data (union-member tags such as ``'int'`` or
    ``'function-after[...]'``) are dropped, except a trailing key (a missing
    field), which is kept.
    """
    out: list[Any] = []
    node = data
    found = True
    for i, part in enumerate(loc):
        if isinstance(node, dict) and isinstance(part, str) and part in node:
            out.append(part)
            node = node[part]
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            out.append(part)
            node = node[part]
        elif i == len(loc) - 1 and isinstance(part, (str, int)) and isinstance(node, dict):
            out.append(part)
            found = False
        # otherwise: a tag of pydantic's (union member, validator) — skip it
    return tuple(out), found


def _show_key(key: str) -> str:
    """A key as typed, or its repr when it would be unreadable in a message."""
    ok = key and key.isprintable() and key.strip() == key and "." not in key
    return key if ok else repr(key)


def _dotted(path: Sequence[Any]) -> str:
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + _show_key(str(part))
    return text or "(top level)"


def _short_repr(value: Any, limit: int = 60) -> str:
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - e.g. ints too long to print
        return f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def format_validation_error(
    error: Any, loaded: LoadedYAML, model_cls: type | None = None
) -> StudyFileError:
    """Turn a pydantic ``ValidationError`` into one :class:`StudyFileError`.

    Parameters
    ----------
    error : pydantic.ValidationError
        The error raised by ``model_cls.model_validate(loaded.data)``.
    loaded : LoadedYAML
        The loaded file (data and positions).
    model_cls : type, optional
        The model validated; used for did-you-mean suggestions on unknown keys.

    Returns
    -------
    StudyFileError
        Its message has one line per problem, sorted by position::

            study.yaml:6:3: fem.n_elments: unknown key (did you mean 'n_elements'?)
            study.yaml:2:1: fem.radius: Field required

        Unknown keys point at the key; missing fields at the mapping that
        lacks them; other errors at the key (or item) holding the bad value.
    """
    lines: list[tuple[tuple[int, int], str]] = []
    for err in error.errors(include_url=False):
        loc = tuple(err.get("loc", ()))
        path, found = _data_loc(loaded.data, loc)
        kind = err.get("type", "")
        if kind == "missing" or not found:
            pos_path = path[:-1]
        else:
            pos_path = path
        pos = loaded.locations.position(pos_path) or (0, 0)
        where = loaded.locations.where(pos_path)
        msg = " ".join(str(err.get("msg", "invalid value")).split())
        if kind == "extra_forbidden":
            msg = "unknown key"
            if model_cls is not None and path and isinstance(path[-1], str):
                allowed = _allowed_names(_models_at(model_cls, path[:-1]))
                hint = did_you_mean(path[-1], allowed)
                if hint:
                    msg += f" ({hint})"
                elif allowed:
                    msg += f" (allowed: {', '.join(allowed)})"
        elif kind != "missing" and "input" in err and not isinstance(err["input"], dict):
            msg += f" (got {_short_repr(err['input'])})"
        lines.append((pos, f"{where}: {_dotted(path)}: {msg}"))
    lines.sort(key=lambda item: item[0])
    n = len(lines)
    header = "" if n == 1 else f"{loaded.source}: {n} problems in the study file:\n"
    return StudyFileError(header + "\n".join(text for _, text in lines))


def validate_model(loaded: LoadedYAML, model_cls: type[_M]) -> _M:
    """Validate loaded data against a pydantic model, with located errors.

    Parameters
    ----------
    loaded : LoadedYAML
        Output of :func:`load_yaml`.
    model_cls : type
        A pydantic model class (preferably with
        ``model_config = ConfigDict(extra="forbid", frozen=True)``).

    Returns
    -------
    model_cls instance

    Raises
    ------
    StudyFileError
        One error listing every validation problem with ``file:line:col``.
    """
    from pydantic import ValidationError

    try:
        return model_cls.model_validate(loaded.data)  # type: ignore[attr-defined,no-any-return]
    except ValidationError as exc:
        raise format_validation_error(exc, loaded, model_cls) from None


def load_model(path: str | os.PathLike[str], model_cls: type[_M]) -> _M:
    """Load a YAML study file and validate it as ``model_cls``.

    Parameters
    ----------
    path : path-like
        The YAML file.
    model_cls : type
        A pydantic model class.

    Returns
    -------
    model_cls instance

    Raises
    ------
    StudyFileError
        For any problem of reading, parsing or validation, with location.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from pydantic import BaseModel, ConfigDict
    >>> class Fem(BaseModel):
    ...     model_config = ConfigDict(extra="forbid", frozen=True)
    ...     n_elements: int
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.yaml"
    >>> _ = p.write_text("n_elemnts: 3\\n")
    >>> try:
    ...     load_model(p, Fem)
    ... except StudyFileError as e:
    ...     print("did you mean 'n_elements'?" in str(e))
    True
    """
    return validate_model(load_yaml(path), model_cls)


# --------------------------------------------------------------------------- extends
#: The key of a study file naming the study it changes (a shipped name or a path).
EXTENDS_KEY = "extends"

#: Keys a study never takes from the study it extends: its own name (which names its
#: run folder, so a variant never writes into the base's results).
NOT_INHERITED = ("name",)

#: Longest chain of ``extends`` followed (a → b → … ); a longer one is refused.
MAX_EXTENDS_DEPTH = 8


def deep_merge(base: Any, over: Any) -> Any:
    """``over`` on top of ``base``: what ``over`` does not set is ``base``'s.

    Mappings merge key by key, recursively, so a partial section changes only its own
    keys.  A list, a scalar or ``null`` replaces the base value whole, and so does a
    mapping whose ``kind`` differs from the base's (another reference or length law:
    the base's other keys belong to its kind).

    Examples
    --------
    >>> deep_merge({"c": {"f": 2000.0, "w": {"b": 1, "c": 0}}}, {"c": {"f": 1500.0}})
    {'c': {'f': 1500.0, 'w': {'b': 1, 'c': 0}}}
    >>> deep_merge({"r": {"kind": "pulses", "period": 0.4}}, {"r": {"kind": "step"}})
    {'r': {'kind': 'step'}}
    >>> deep_merge({"radii": [1, 2, 3]}, {"radii": [4]})
    {'radii': [4]}
    """
    if not (isinstance(base, dict) and isinstance(over, dict)):
        return over
    if "kind" in base and "kind" in over and base["kind"] != over["kind"]:
        return over
    out = dict(base)
    for key, value in over.items():
        out[key] = deep_merge(base[key], value) if key in base else value
    return out


def _data_paths(data: Any, path: DataPath = ()) -> Iterable[DataPath]:
    yield path
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _data_paths(value, (*path, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _data_paths(value, (*path, i))


def _merged_locations(base: LoadedYAML, over: LoadedYAML, data: dict[str, Any]) -> Locations:
    """Where each part of the merged ``data`` was written: ``over``'s file where it sets
    the path, else the base's (and, through it, the file the base took it from)."""
    positions: dict[DataPath, tuple[int, int]] = {}
    sources: dict[DataPath, str] = {}
    for path in _data_paths(data):
        loc = over.locations if path in over.locations.positions else base.locations
        if path in loc.positions:
            positions[path] = loc.positions[path]
            sources[path] = loc.sources.get(path, loc.source)
    return Locations(over.source, positions, sources)


def load_extended(path: str | os.PathLike[str],
                  resolve: typing.Callable[[str, Path], Path],
                  _chain: tuple[Path, ...] = ()) -> LoadedYAML:
    """Load a study file and, if it has ``extends: BASE``, the base under it (deep merge).

    Parameters
    ----------
    path : path-like
        The study file.
    resolve : callable
        ``resolve(BASE, folder of the file) -> Path`` of the base file; raises
        :class:`StudyFileError` (without a position) for an unknown one.

    Returns
    -------
    LoadedYAML
        The merged data without ``extends`` and without the base's ``name``
        (:data:`NOT_INHERITED`); every path points at the file and line that set it.

    Raises
    ------
    StudyFileError
        As :func:`load_yaml`, or a bad, unknown or circular ``extends`` (located).
    """
    loaded = load_yaml(path)
    if EXTENDS_KEY not in loaded.data:
        return loaded
    chain = (*_chain, Path(path).resolve())
    ref = loaded.data[EXTENDS_KEY]
    where = (EXTENDS_KEY,)
    if not isinstance(ref, str) or not ref.strip():
        raise loaded.error(where, f"must be the name of a shipped study or the path of a "
                           f"study file, got {_short_repr(ref)}")
    try:
        base_path = resolve(ref, Path(path).parent)
    except StudyFileError as exc:
        raise loaded.error(where, str(exc)) from None
    if base_path.resolve() in chain:
        raise loaded.error(where, f"{ref!r} extends this file again (a cycle: "
                           f"{' -> '.join(p.name for p in (*chain, base_path))})")
    if len(chain) > MAX_EXTENDS_DEPTH:
        raise loaded.error(where, f"more than {MAX_EXTENDS_DEPTH} files extend each other")
    base = load_extended(base_path, resolve, chain)
    base = LoadedYAML({k: v for k, v in base.data.items() if k not in NOT_INHERITED},
                      base.locations)
    over = LoadedYAML({k: v for k, v in loaded.data.items() if k != EXTENDS_KEY},
                      loaded.locations)
    data = deep_merge(base.data, over.data)
    return LoadedYAML(data, _merged_locations(base, over, data))
