"""Errors that spinectl raises on bad input; the CLI prints them as one line.

A message names fields and files, never command-line flags. Where the caller can change a
setting to get past the error, the message names the library's parameter with
:func:`option` (```force=True```); the command line shows its flag instead (``--force``).
"""

import re

#: How :func:`option` writes a parameter inside a message.
OPTION = re.compile(r"`(\w+)=([^`]*)`")


def option(name: str, value: str = "True") -> str:
    """A parameter the caller can set, as a message names it: ```name=value```.

    Parameters
    ----------
    name : str
        The library parameter (``force``, ``recompute``, ``resistance``).
    value : str
        Its value (``True`` for a switch, or what to give, such as ``OHM``).

    Returns
    -------
    str
    """
    return f"`{name}={value}`"


def as_flags(message: str) -> str:
    """A message with every :func:`option` shown as the command line's flag
    (```force=True``` -> ``--force``, ```resistance=OHM``` -> ``--resistance OHM``).

    Parameters
    ----------
    message : str

    Returns
    -------
    str
    """
    def flag(m):
        name, value = "--" + m.group(1).replace("_", "-"), m.group(2)
        return name if value == "True" else f"{name} {value}"
    return OPTION.sub(flag, message)



class SpinectlError(Exception):
    """Base class: a user-facing error whose message is one line naming what is wrong."""


class ConfigError(SpinectlError, ValueError):
    """A parameter file or a parameter value that is missing, mistyped or impossible."""


class DataError(SpinectlError, ValueError):
    """A data file (CSV) that is malformed: missing column, NaN, wrong units, ..."""


class DomainError(SpinectlError, ValueError):
    """A model evaluated outside the domain where its equations hold."""


class SimulationError(SpinectlError, RuntimeError):
    """A simulation that diverged (NaN or inf state) or could not be set up."""


class SolverError(SpinectlError, RuntimeError):
    """A numerical solver (fit, trim, NLP) that failed; the message carries its diagnosis."""


class OutputExistsError(SpinectlError, FileExistsError):
    """An output that exists already and would be overwritten without ``force``."""
