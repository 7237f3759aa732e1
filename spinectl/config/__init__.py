"""Configuration schema: one validator for every table of the parameter file and the
sweep spec, built from the fields of typed dataclasses (:func:`setting`, :func:`parse`;
:func:`check` for a record built in code)."""

from ._schema import check, check_keys, convert, parse, setting, show, unknown_key

__all__ = ["check", "check_keys", "convert", "parse", "setting", "show", "unknown_key"]
