"""Export a closed-loop controller to standalone C99 for the module's microcontroller.

The exported code is CasADi's code generation of the *same* controller Function that
the simulator rolls with the plant (:meth:`spinectl.simulate.Controller.build`,
``(xc, meas, cmd, pc) -> (xc_next, u, aux)``), plus a thin wrapper (rendered from the
jinja2 templates in ``spinectl/templates/export``) that gives it a small embedded API::

    spine_ctrl_state s;              /* caller-owned, statically sized: no malloc  */
    spine_ctrl_init(&s);             /* controller state xc0                       */
    every plant sample T_s:          /* inner (current/torque) loop sample time    */
        spine_ctrl_step(&s, theta, i_left, i_right, ref, duty_left, duty_right);

The numeric controller parameters (gains, gain-schedule tables, torque lookup table,
limits: ``pvec()``) are embedded as a ``const`` array, so the exported controller is
exactly the simulated one with its parameters frozen. What the exporter reads from a
controller is written down in :class:`ExportableController` (and the optional
:class:`MultiRateController`, :class:`NamedLayout`, :class:`CascadedPIController`).

Files written to the output folder (``NAME`` defaults to ``spine_ctrl``):

``NAME.h`` / ``NAME.c``
    the API (state struct, init, step); sizes as macros.
``NAME_core.h`` / ``NAME_core.c``
    the CasADi-generated controller step (``casadi_real`` = float or double).
``README.md``
    API, units, sample times, state layout, embedded parameters, measured figures.
``export.json``
    machine-readable description (sizes, parameters, xc0, figures).

CasADi's generated code leaves some function parameters unused (``mem``, ``iw``...);
the generator adds ``(void)name;`` so that the sources compile cleanly with
``-Wall -Wextra -Werror -std=c99``.

On the host, :func:`compile_host` builds the generated sources together with a small
test harness (:func:`harness_source`) into a shared library driven through ctypes
(:class:`HostController`): the verification against the model and the per-step
timing use it.

Modules: ``_contract`` (the controller protocols), ``_generate`` (the sources),
``_ccode`` (C text transforms), ``_templates`` (jinja2), ``_markdown`` (README.md),
``_host`` (host build, harness), ``_reference`` (the CasADi reference run),
``_result``, ``_export`` (the whole export), ``_controller`` (the cascaded PI or PIDF
from schedule and table files), ``_layout`` (the state and parameter names of a cascaded
controller).

Processor in the loop (:func:`pil`, :func:`run_pil`): the exported C cross-compiled for a
Cortex-M4F (``_pil_build``, firmware templates in ``spinectl/templates/pil``), run under
QEMU (``_pil_session``, frames in ``_pil_protocol``) against the plant on the host
(``_pil``), with its flash, RAM and instructions per step reported (``_pil_report``).
"""

from ._ccode import PRECISIONS
from ._contract import (
    CascadedPIController,
    ExportableController,
    MultiRateController,
    NamedLayout,
    exportable,
    loop_every,
)
from ._controller import ARCHS, build_controller, load_schedule
from ._export import export_c
from ._generate import controller_function, generate_sources
from ._host import (
    STRICT_FLAGS,
    CompilerError,
    HostController,
    compile_host,
    harness_source,
    object_size,
    require_compiler,
    undefined_symbols,
)
from ._markdown import describe
from ._pil import CLOCK_MHZ, PILController, PILRun, run_pil
from ._pil_build import (
    DEBIAN_PACKAGES,
    MPS2_AN386,
    Board,
    PILBuildError,
    PILImage,
    PILToolsMissing,
    Toolchain,
    build_image,
)
from ._pil_build import find_tools as find_pil_tools
from ._pil_build import require_tools as require_pil_tools
from ._pil_report import pil, write_pil
from ._pil_report import summary as pil_summary
from ._pil_session import ICOUNT_SHIFT, Hello, PILError, PILSession
from ._reference import casadi_reference, synthetic_inputs
from ._result import ExportResult

__all__ = ["ARCHS", "PRECISIONS", "STRICT_FLAGS", "CascadedPIController", "CompilerError",
           "ExportResult", "ExportableController", "HostController", "MultiRateController",
           "NamedLayout", "build_controller", "casadi_reference", "compile_host",
           "controller_function", "describe", "export_c", "exportable", "generate_sources",
           "harness_source", "load_schedule", "loop_every", "object_size", "require_compiler",
           "synthetic_inputs", "undefined_symbols",
           # processor in the loop
           "CLOCK_MHZ", "DEBIAN_PACKAGES", "ICOUNT_SHIFT", "MPS2_AN386", "Board", "Hello",
           "PILBuildError", "PILController", "PILError", "PILImage", "PILRun", "PILSession",
           "PILToolsMissing", "Toolchain", "build_image", "find_pil_tools", "pil",
           "pil_summary", "require_pil_tools", "run_pil", "write_pil"]
