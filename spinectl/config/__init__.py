"""Configuration schema: one validator for every table of the parameter file and the
sweep spec, built from the fields of typed dataclasses (:func:`setting`, :func:`parse`)."""

from ._schema import check_keys, convert, parse, setting, show, unknown_key

__all__ = ["check_keys", "convert", "parse", "setting", "show", "unknown_key"]
