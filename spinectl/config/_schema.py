"""One validator for every configuration table, built from a dataclass's fields.

A configuration record is a frozen dataclass whose fields are declared with
:func:`setting`: the type comes from the annotation (``int``, ``float``, ``bool``,
``str``, ``tuple[float, ...]``, each optionally ``| None``), the physical range and the
unit from the metadata. :func:`parse` reads one TOML table into such a record and
raises one :class:`~spinectl.errors.ConfigError` line naming the file, the field and
what was expected: an unknown key (with the closest valid name), a missing field, a
wrong type, a non-finite number (also inside lists), a value out of range, a list of
the wrong length. :func:`check` applies the same type and range checks to a record built
in code (the records call it from ``__post_init__``), with the same message less the file.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from dataclasses import MISSING

from ..errors import ConfigError

#: Metadata key of the settings declared with :func:`setting`.
_KEY = "spinectl"


def setting(default=MISSING, *, unit: str = "", ge: float | None = None,
            gt: float | None = None, le: float | None = None, lt: float | None = None,
            choices: tuple | None = None, per_joint: bool = False, scalar_ok: bool = False,
            min_len: int = 1):
    """A dataclass field with the checks :func:`parse` applies.

    Parameters
    ----------
    default : optional
        Default value; without one the field is required.
    unit : str
        SI unit of the value (documentation and messages).
    ge, gt, le, lt : float, optional
        Inclusive / exclusive lower and upper bounds, applied to every element of a list.
    choices : tuple, optional
        The allowed values (strings).
    per_joint : bool
        A list with one value per joint (``parse(..., joints=n)``).
    scalar_ok : bool
        A per-joint list may be given as one number, used for every joint.
    min_len : int
        Least length of a list.

    Returns
    -------
    dataclasses.Field
    """
    meta = {_KEY: dict(unit=unit, ge=ge, gt=gt, le=le, lt=lt, choices=choices,
                       per_joint=per_joint, scalar_ok=scalar_ok, min_len=min_len)}
    if default is MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def show(value) -> str:
    """A value as a user wrote it: plain numbers (no ``np.float64(...)``), quoted strings,
    lists in brackets.

    Parameters
    ----------
    value : object
        Number, string, bool, list or tuple (numpy scalars and arrays too).

    Returns
    -------
    str
    """
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(show(v) for v in value) + "]"
    return repr(value)


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _bounds_text(m: dict) -> str:
    parts = [f"{op} {m[k]:g}" for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
             if m.get(k) is not None]
    return " and ".join(parts)


def _in_bounds(x: float, m: dict) -> bool:
    return ((m["gt"] is None or x > m["gt"]) and (m["ge"] is None or x >= m["ge"])
            and (m["lt"] is None or x < m["lt"]) and (m["le"] is None or x <= m["le"]))


def _unwrap(kind):
    """(base type, optional) of an annotation such as ``float | None``."""
    args = typing.get_args(kind)
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return kind, False


def _convert(value, kind, m: dict, name: str, joints: int | None):
    """``value`` checked against the field's type and range; ``name`` prefixes errors."""
    rng = _bounds_text(m)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {show(value)}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {show(value)}")
        if m["choices"] and value not in m["choices"]:
            raise ConfigError(f"{name}: expected one of {', '.join(map(repr, m['choices']))}, "
                              f"got {show(value)}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer{' ' + rng if rng else ''}, "
                              f"got {show(value)}")
        if not _in_bounds(value, m):
            raise ConfigError(f"{name}: expected an integer {rng}, got {show(value)}")
        return value
    if kind is float:
        if not _is_number(value) or not math.isfinite(value):
            what = "a finite number" if _is_number(value) else "a number"
            raise ConfigError(f"{name}: expected {what}{' ' + rng if rng else ''}, "
                              f"got {show(value)}")
        if not _in_bounds(value, m):
            raise ConfigError(f"{name}: expected a number {rng}, got {show(value)}")
        return float(value)
    if typing.get_origin(kind) is tuple and typing.get_args(kind)[0] in (str, int):
        item = typing.get_args(kind)[0]
        what = "strings" if item is str else "integers"
        if item is str and isinstance(value, str):
            value = [value]
        ok = isinstance(value, list | tuple) and len(value) >= m["min_len"] and all(
            isinstance(v, item) and not isinstance(v, bool) for v in value)
        if not ok:
            raise ConfigError(f"{name}: expected a list of {what}, got {show(value)}")
        for i, v in enumerate(value):
            if item is int and not _in_bounds(v, m):
                raise ConfigError(f"{name}: element {i + 1} of {show(value)}: expected an "
                                  f"integer {rng}, got {v}")
        return tuple(value)
    if typing.get_origin(kind) is tuple:
        n = joints if m["per_joint"] else None
        count = f"{n} numbers (one per joint)" if n else "a list of numbers"
        expect = (f"one number or {count}" if m["scalar_ok"] else count) + (
            f", each {rng}" if rng else "")
        if _is_number(value) and m["scalar_ok"]:
            value = [value] * (n or 1)
        if not isinstance(value, list | tuple) or not all(_is_number(v) for v in value):
            raise ConfigError(f"{name}: expected {expect}, got {show(value)}")
        if (n and len(value) != n) or len(value) < m["min_len"]:
            raise ConfigError(f"{name}: expected {expect}, got {len(value)} values "
                              f"{show(value)}")
        for i, v in enumerate(value):
            if not math.isfinite(v) or not _in_bounds(v, m):
                raise ConfigError(f"{name}: element {i + 1} of {show(value)}: expected "
                                  f"{'a finite number' if not rng else 'a number ' + rng}, "
                                  f"got {show(v)}")
        return tuple(float(v) for v in value)
    raise TypeError(f"unsupported setting type {kind!r} of {name}")  # a schema bug


def convert(value, kind, name: str, **checks):
    """One value checked as :func:`parse` checks a field of type ``kind``.

    Parameters
    ----------
    value : object
        The value as read from TOML.
    kind : type
        ``bool``, ``int``, ``float``, ``str``, ``tuple[float, ...]``, ``tuple[int, ...]``
        or ``tuple[str, ...]``.
    name : str
        Prefix of the error message, e.g. ``"spec.toml: field 'sweep.seeds'"``.
    **checks
        The keyword arguments of :func:`setting` (``ge``, ``gt``, ``le``, ``lt``,
        ``choices``, ``min_len``).

    Returns
    -------
    object
        The value converted (floats as float, lists as tuples).
    """
    m = setting(**checks).metadata[_KEY]
    return _convert(value, kind, m, name, None)


def unknown_key(key: str, valid, name: str) -> ConfigError:
    """The error for an unknown key, with the closest valid name suggested.

    Parameters
    ----------
    key : str
        The key found.
    valid : iterable of str
        The keys that are allowed.
    name : str
        Prefix naming the file and the table, e.g. ``"spine.toml: field 'mpc.{}'"``
        (``{}`` is replaced by ``key``).

    Returns
    -------
    ConfigError
    """
    valid = list(valid)
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = (f"did you mean {close[0]!r}?" if close
            else f"expected one of {', '.join(valid)}")
    return ConfigError(f"{name.format(key)}: unknown ({hint})")


def parse(cls, table, where: str, section: str, *, joints: int | None = None,
          base=None):
    """Read the TOML table ``table`` into the settings record ``cls``.

    Parameters
    ----------
    cls : type
        A frozen dataclass whose fields are declared with :func:`setting` (fields
        declared otherwise are not read from files).
    table : dict
        The table as parsed from TOML (or keyword arguments).
    where : str
        The file (or object) the table comes from, first in every message.
    section : str
        Name of the table in the file, e.g. ``"mechanics"``; messages name fields as
        ``section.key``.
    joints : int, optional
        Number of joints: the length of per-joint lists.
    base : cls, optional
        Values of fields absent from ``table`` (instead of the field defaults).

    Returns
    -------
    cls
        The record; required fields missing from ``table`` raise.

    Raises
    ------
    ConfigError
        One line: ``"<where>: field '<section>.<key>': expected ..., got ..."``.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [{section}] must be a table, got {show(table)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if _KEY in f.metadata}
    hints = typing.get_type_hints(cls)
    for key in table:
        if key not in fields:
            raise unknown_key(key, fields, f"{where}: field '{section}.{{}}'")
    kw = {}
    for key, f in fields.items():
        name = f"{where}: field '{section}.{key}'"
        if key not in table:
            if base is not None:
                kw[key] = getattr(base, key)
            elif f.default is MISSING and f.default_factory is MISSING:
                raise ConfigError(f"{where}: missing field '{section}.{key}'")
            continue
        kind, optional = _unwrap(hints[key])
        value = table[key]
        kw[key] = None if (value is None and optional) else _convert(
            value, kind, f.metadata[_KEY], name, joints)
    try:
        return cls(**kw) if base is None else dataclasses.replace(base, **kw)
    except ConfigError as e:  # a check of the record's own (__post_init__): name the file
        raise ConfigError(f"{where}: {e}") from None


@functools.cache
def _settings(cls) -> tuple:
    """(name, base type, optional, checks) of every field of ``cls`` declared with
    :func:`setting`."""
    hints = typing.get_type_hints(cls)
    return tuple((f.name, *_unwrap(hints[f.name]), f.metadata[_KEY])
                 for f in dataclasses.fields(cls) if _KEY in f.metadata)


def _plain(value):
    """A value as TOML would give it: numpy scalars and arrays as Python numbers and
    lists, tuples element by element."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def check(record, section: str) -> None:
    """Raise on the first field of ``record`` outside its type or range, as :func:`parse`
    would for the same value read from a file.

    The records of the configuration tables call it from ``__post_init__``, so that a
    record built by its constructor, by :func:`dataclasses.replace` or from a file
    refuses the same values with the same message. List lengths that depend on the
    number of joints are the loader's (:func:`parse` with ``joints``).

    Parameters
    ----------
    record : dataclass instance
        A record whose fields are declared with :func:`setting`.
    section : str
        Name of the record's table in a parameter file, e.g. ``"gains"``.

    Raises
    ------
    ConfigError
        One line: ``"field '<section>.<key>': expected ..., got ..."`` (what
        :func:`parse` says after the file's name).

    Examples
    --------
    >>> from spinectl.params import Load
    >>> Load(mass_kg=0.458, arm_m=0.0)
    Traceback (most recent call last):
        ...
    spinectl.errors.ConfigError: field 'load.arm_m': expected a number > 0, got 0.0
    """
    for key, kind, optional, m in _settings(type(record)):
        value = getattr(record, key)
        if not (value is None and optional):
            _convert(_plain(value), kind, m, f"field '{section}.{key}'", None)


def check_keys(table: dict, valid, where: str, section: str | None = None) -> None:
    """Raise on the first key of ``table`` not in ``valid`` (closest name suggested).

    Parameters
    ----------
    table : dict
        A parsed TOML table (or the whole document).
    valid : iterable of str
        The keys that are allowed.
    where : str
        The file, first in the message.
    section : str, optional
        The table's name; ``None`` for the top level of a file.
    """
    valid = list(valid)
    for key in table:
        if key not in valid:
            prefix = (f"{where}: field '{section}.{{}}'" if section
                      else f"{where}: table or key '{{}}'")
            raise unknown_key(key, valid, prefix)
