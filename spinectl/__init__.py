"""spinectl: model-based control and identification of the reluctance-actuated spine.

Data flows one way: parameters (:func:`load_params`) -> symbolic model
(:class:`Spine`) -> fit | linearize | simulate | control -> results -> report.
"""

from .errors import SpinectlError
from .flux import FluxCoeffs
from .model import Spine
from .params import SpineParams, load_params

__all__ = ["FluxCoeffs", "Spine", "SpineParams", "SpinectlError", "load_params"]
__version__ = "0.1.0"  # the one place of the version (pyproject.toml reads it)
