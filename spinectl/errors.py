"""Errors that spinectl raises on bad input; the CLI prints them as one line."""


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
    """An output that exists already and would be overwritten without --force."""
