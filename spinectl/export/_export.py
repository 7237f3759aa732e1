"""The whole export: sources, ``export.json``, the host build and its figures, README.md,
written atomically to one folder."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import io
from ..model import Spine
from ._contract import ExportableController
from ._generate import generate_sources
from ._host import compile_host, object_size, require_compiler
from ._markdown import _readme
from ._reference import casadi_reference, synthetic_inputs
from ._result import ExportResult


def export_c(controller: ExportableController, model: Spine, out: str | Path, *,
             precision: str = "double", name: str = "spine_ctrl", force: bool = False,
             build: bool = True, title: str | None = None, command: str = "",
             check_steps: int = 2000, timing: bool = True) -> ExportResult:
    """Export ``controller`` to a folder of standalone C99 (written atomically).

    Parameters
    ----------
    controller : ExportableController
        The CasADi controller as the simulator runs it.
    model : Spine
        Fixes N and the sample times (``params.timing``).
    out : path
        Output folder; never overwritten unless ``force``.
    precision : {"double", "single"}
        C type of every number (``double`` or ``float``).
    name : str
        C prefix of the exported symbols and files.
    force : bool
        Replace an existing ``out``.
    build : bool
        Compile on the host: strict-flag compile check, object size with ``-Os``, a
        self-check against the CasADi Function over ``check_steps`` synthetic steps and
        (``timing``) the time per step. Needs a C compiler (:class:`CompilerError`).
    title : str, optional
        Controller description in the sources and the README (default: its name).
    command : str
        The command that regenerates the folder (documentation).
    check_steps : int
        Steps of the self-check (0: none).
    timing : bool
        Measure the host time per step.

    Returns
    -------
    ExportResult
        What was written and measured.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from spinectl import Spine, controllers, load_params
    >>> from spinectl.export import export_c
    >>> p = load_params()
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     res = export_c(controllers.make("pi-current", p), Spine(p), Path(tmp) / "ctrl",
    ...                    build=False)           # sources only: no host compiler needed
    ...     sorted(f.name for f in (Path(tmp) / "ctrl").iterdir())
    ['README.md', 'export.json', 'spine_ctrl.c', 'spine_ctrl.h', 'spine_ctrl_core.c',
     'spine_ctrl_core.h']
    """
    out = io.check_writable(out, force)
    cc = require_compiler() if build else None
    with io.output_dir(out, force) as tmp:
        meta = generate_sources(controller, model, tmp, precision=precision, name=name,
                                title=title, command=command)
        res = ExportResult(out, name, precision, model.n, meta["nxc"], meta["naux"],
                           meta["npc"], meta["dt_s"], compiler=cc)
        res.source_bytes = {p: (tmp / p).stat().st_size for p in
                            (f"{name}.h", f"{name}.c", f"{name}_core.h", f"{name}_core.c")}
        (tmp / "export.json").write_text(json.dumps(meta, indent=1))
        if build:
            res.object_bytes = object_size(tmp, meta, cc)
            host = compile_host(tmp, ("-O2",), cc)
            res.state_bytes = host.state_bytes
            if check_steps > 0:
                ins = synthetic_inputs(model, check_steps)
                duty_c, _, _ = host.run(*ins)
                duty_py, _, _ = casadi_reference(controller, model, *ins)
                res.check_error = float(np.max(np.abs(duty_c - duty_py)))
                res.check_steps = check_steps
            if timing:
                res.step_ns = host.time_per_step_ns()[0]
        meta["figures"] = {"source_bytes": res.source_bytes, "object_bytes": res.object_bytes,
                           "state_bytes": res.state_bytes,
                           "step_ns": res.step_ns, "check_error": res.check_error,
                           "check_steps": res.check_steps, "compiler": cc,
                           "measured": time.strftime("%Y-%m-%d %H:%M:%S")}
        (tmp / "export.json").write_text(json.dumps(meta, indent=1))
        (tmp / "README.md").write_text(_readme(meta, res))
    return res
