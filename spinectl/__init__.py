"""spinectl: model-based control and identification of the reluctance-actuated spine.

Data flows one way: parameters (:func:`load_params`) -> symbolic model
(:class:`Spine`) -> fit | linearize | simulate | control -> results -> report.

The names below are imported on first use, so ``import spinectl`` (and the start of a
sweep's worker process) does not wait for CasADi and SciPy.
"""

import importlib

from .errors import SpinectlError

#: Where each lazily imported public name lives.
_LAZY = {"FluxCoeffs": ".flux", "Spine": ".model", "SpineParams": ".params",
         "load_params": ".params"}

__all__ = ["FluxCoeffs", "Spine", "SpineParams", "SpinectlError", "load_params"]
__version__ = "0.1.0"  # the one place of the version (pyproject.toml reads it)


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
