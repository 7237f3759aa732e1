"""Generation of the C sources: CasADi's code of the controller step (``NAME_core``) and
the API around it (``NAME.h``, ``NAME.c``) from ``templates/export``."""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import re
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigError
from ..model import Spine
from ._ccode import PRECISIONS, _c_array, _mark_unused_parameters, _to_single, _work_sizes
from ._contract import ExportableController, exportable, loop_every
from ._layout import layout_names
from ._markdown import describe, loops
from ._templates import render

#: C identifier for the exported controller (prefix of every symbol and file).
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _version() -> str:
    try:
        return importlib.metadata.version("spinectl")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - source checkout
        return "unknown"


def _dense_copy(f: ca.Function, name: str) -> ca.Function:
    """``f`` under a new name with dense column-vector inputs and outputs (the generated
    code then reads and writes plain arrays)."""
    sym = ca.SX if f.is_a("SXFunction") else ca.MX
    for i in range(f.n_in()):
        if f.size2_in(i) != 1:
            raise ConfigError(f"controller Function {f.name()}: input {f.name_in(i)} is not a "
                              "column vector")
    args = [sym.sym(f.name_in(i), f.size1_in(i)) for i in range(f.n_in())]
    outs = [ca.densify(o) for o in f.call(args)]
    for i, o in enumerate(outs):
        if o.size2() != 1:
            raise ConfigError(f"controller Function {f.name()}: output {f.name_out(i)} is not a "
                              "column vector")
    return ca.Function(name, args, outs, f.name_in(), f.name_out())


def controller_function(controller: ExportableController, model: Spine) -> ca.Function:
    """The controller step exactly as the simulator builds it, checked for the C API.

    Parameters
    ----------
    controller : ExportableController
        A reference-tracking CasADi controller.
    model : Spine
        The spine (N joints).

    Returns
    -------
    casadi.Function
        ``(xc, meas, cmd, pc) -> (xc_next, u, aux)`` with the sizes the C API assumes.
    """
    controller = exportable(controller)
    f = controller.build(model)
    n = model.n
    want_in = (controller.nxc, 3 * n, n, controller.pvec().size)
    if f.n_in() != 4 or f.n_out() != 3:
        raise ConfigError(f"controller {controller.name}: build() must return a Function "
                          f"(xc, meas, cmd, pc) -> (xc_next, u, aux), got {f}")
    for i, (lbl, want) in enumerate(zip(("xc", "meas", "cmd", "pc"), want_in, strict=True)):
        if f.numel_in(i) != want:
            raise ConfigError(f"controller {controller.name}: input {lbl} has {f.numel_in(i)} "
                              f"entries, expected {want}")
    if f.numel_out(0) != controller.nxc or f.numel_out(1) != 2 * n:
        raise ConfigError(f"controller {controller.name}: outputs xc_next/u have "
                          f"{f.numel_out(0)}/{f.numel_out(1)} entries, expected "
                          f"{controller.nxc}/{2 * n}")
    return f


def _names(names: Sequence[str] | None, count: int) -> list[str] | None:
    """The controller's names for its xc / aux / pc entries, when it gives ``count``."""
    if names is not None and len(names) == count:
        return [str(s) for s in names]
    return None


def c_comment(text: str) -> str:
    """``text`` made safe inside a C block comment: a ``*/`` or ``/*`` in it (an output
    path, a file name) can neither end the comment nor open a nested one, and control
    characters, non-ASCII characters and line breaks are shown as escapes.

    Parameters
    ----------
    text : str

    Returns
    -------
    str
        Printable ASCII without ``*/`` or ``/*``.

    Examples
    --------
    >>> c_comment("--out a*/b")
    '--out a* /b'
    """
    out = []
    for ch in str(text):
        if " " <= ch <= "~":
            out.append(ch)
        else:
            out.append(ch.encode("unicode_escape").decode("ascii"))
    s = "".join(out)
    while "*/" in s or "/*" in s:
        s = s.replace("*/", "* /").replace("/*", "/ *")
    return s


def generate_sources(controller: ExportableController, model: Spine, folder: str | Path, *,
                     precision: str = "double", name: str = "spine_ctrl",
                     title: str | None = None, command: str = "") -> dict:
    """Write ``NAME.h/.c`` and ``NAME_core.h/.c`` for ``controller`` into ``folder``.

    Parameters
    ----------
    controller : ExportableController
        A reference-tracking CasADi controller (``build``, ``pvec``, ``xc0``).
    model : Spine
        Fixes N and the sample times (``params.timing``).
    folder : path
        Existing folder to write into.
    precision : {"double", "single"}
        C type of every number (``double`` or ``float``).
    name : str
        C identifier used as the prefix of every exported symbol and file.
    title : str, optional
        Controller description (default: its name).
    command : str
        The command that regenerates the folder (documentation).

    Returns
    -------
    dict
        Description written later to ``export.json`` (sizes, parameters, xc0, ...).
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"precision: expected one of {sorted(PRECISIONS)}, got {precision!r}")
    if not _IDENT.match(name):
        raise ConfigError(f"name: {name!r} is not a C identifier")
    folder = Path(folder)
    f = controller_function(controller, model)
    core = _dense_copy(f, f"{name}_core")
    n = model.n
    pc = np.asarray(controller.pvec(), dtype=float).ravel()
    xc0 = np.asarray(controller.xc0(model, model.x0()), dtype=float).ravel()
    if xc0.size != controller.nxc:
        raise ConfigError(f"controller {controller.name}: xc0 has {xc0.size} entries, "
                          f"expected {controller.nxc}")
    naux = core.numel_out(2)
    ctype = PRECISIONS[precision]
    fsuf = "f" if precision == "single" else ""
    itype = "int"
    cg = ca.CodeGenerator(f"{name}_core.c", {
        "with_header": True, "casadi_real": ctype, "casadi_int": itype, "with_export": False,
        "mex": False, "main": False, "verbose": False})
    cg.add(core)
    cg.generate(str(folder) + os.sep)
    core_c = folder / f"{name}_core.c"
    core_src = _mark_unused_parameters(core_c.read_text())
    if precision == "single":
        core_src = _to_single(core_src)
    core_c.write_text(core_src)
    work = _work_sizes((folder / f"{name}_core.h").read_text(), f"{name}_core", core)
    dt = model.params.timing.plant_dt_s
    every = loop_every(controller, model, "outer")
    inner_every = loop_every(controller, model, "inner")
    fields = dict(
        name=name, NAME=name.upper(), title=title or controller.name, version=_version(),
        command=command or f"spinectl export-c ... (controller {controller.name})",
        ctype=ctype, itype=itype, precision=precision, n=n, nxc=controller.nxc, naux=naux,
        npc=pc.size, nxc_alloc=max(controller.nxc, 1), naux_alloc=max(naux, 1),
        npc_alloc=max(pc.size, 1), nmeas=3 * n, nu=2 * n, dt_s=float(dt), dt_us=dt * 1e6,
        outer_every=every, outer_dt_us=every * dt * 1e6, inner_every=inner_every,
        sz_arg=max(work["arg"], 4), sz_res=max(work["res"], 3),
        sz_iw_alloc=max(work["iw"], 1), sz_w_alloc=max(work["w"], 1),
        pc_values=_c_array(pc, suffix=fsuf), xc0_values=_c_array(xc0, suffix=fsuf),
        math_include="#include <math.h>\n" if not np.all(np.isfinite(np.r_[pc, xc0])) else "",
    )
    in_c = {**fields, "title": c_comment(fields["title"]),
            "command": c_comment(fields["command"])}  # user text: paths, names
    (folder / f"{name}.h").write_text(render("header.h.j2", **in_c))
    (folder / f"{name}.c").write_text(render("wrapper.c.j2", **in_c))
    xc_names, pc_names = layout_names(controller)
    return {
        "name": name, "title": fields["title"], "controller": controller.name,
        "cache_key": controller.cache_key(), "spinectl_version": fields["version"],
        "casadi_version": ca.__version__, "precision": precision, "n_joints": n,
        "nxc": controller.nxc, "naux": naux, "npc": int(pc.size), "dt_s": float(dt),
        "outer_every": every, "inner_every": inner_every,
        "work": work,
        "xc_names": _names(xc_names, controller.nxc),
        "aux_names": _names(controller.aux_names, naux),
        "pc_names": _names(pc_names, pc.size),
        "controller_class": f"{type(controller).__module__}.{type(controller).__qualname__}",
        "description": describe(controller), **loops(controller),
        "pc": pc.tolist(), "xc0": xc0.tolist(), "command": fields["command"],
        "pc_sha256": hashlib.sha256(pc.tobytes()).hexdigest()[:16],
    }
