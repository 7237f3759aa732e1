"""Host build of an exported folder: strict-flag compiles, object sizes, the symbols the
objects need, and the test harness (``templates/export/harness.c.j2``) compiled into a
shared library driven through ctypes (:class:`HostController`): the verification
against the model and the per-step timing use it."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..codegen import compiler as _find_compiler
from ..errors import SpinectlError
from ._templates import render

#: Flags the generated code must compile cleanly with.
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")


class CompilerError(SpinectlError, RuntimeError):
    """No C compiler found, or the generated code failed to compile."""


def require_compiler() -> str:
    """Path of the host C compiler, or :class:`CompilerError` saying how to get one.

    Returns
    -------
    str
        The compiler (``$CC``, else ``cc``, ``gcc`` or ``clang`` on ``PATH``).
    """
    cc = _find_compiler()
    if cc is None:
        raise CompilerError("no C compiler found ($CC, cc, gcc or clang on PATH): install one "
                            "(e.g. apt-get install gcc) or set CC, or export only the sources "
                            "(build=False)")
    return cc


def harness_source(name: str) -> str:
    """C source of the host test harness of the exported controller ``name``.

    Parameters
    ----------
    name : str
        C prefix of the exported symbols.

    Returns
    -------
    str
        ``NAME_host_run`` (batch run), ``NAME_host_state_bytes`` and ``NAME_host_time_ns``.
    """
    return render("harness.c.j2", name=name, NAME=name.upper())


def _run(cmd, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, cwd=cwd)


def _compile_error(folder: Path, cmd, r) -> CompilerError:
    msg = (r.stderr or r.stdout or "").strip().splitlines()
    first = next((m for m in msg if "error" in m), msg[0] if msg else f"exit {r.returncode}")
    return CompilerError(f"{folder}: generated C did not compile with "
                         f"'{' '.join(map(str, cmd[:6]))} ...': {first.strip()}")


def _meta(folder: Path) -> dict:
    try:
        return json.loads((folder / "export.json").read_text())
    except FileNotFoundError:
        raise SpinectlError(f"{folder}: no export.json (not a spinectl export-c folder)") from None


def object_size(folder: str | Path, meta: dict | None = None, cc: str | None = None,
                opt: str = "-Os") -> dict:
    """Object sizes of the exported sources compiled with the strict flags and ``opt``.

    Parameters
    ----------
    folder : path
        An export folder (``export.json``, ``NAME.c``, ``NAME_core.c``).
    meta : dict, optional
        Its ``export.json`` (read from ``folder`` when not given).
    cc : str, optional
        C compiler (default: :func:`require_compiler`).
    opt : str
        Optimisation flag (default ``-Os``).

    Returns
    -------
    dict
        Summed ``text``, ``data``, ``bss`` [bytes] (binutils ``size``; without it ``text``
        is the object files' size) and ``file``, the object files' bytes.
    """
    folder = Path(folder)
    meta = meta or _meta(folder)
    cc = cc or require_compiler()
    name = meta["name"]
    tot = {"text": 0, "data": 0, "bss": 0, "file": 0}
    with tempfile.TemporaryDirectory() as tmp:
        objs = []
        for src in (f"{name}.c", f"{name}_core.c"):
            obj = Path(tmp, src[:-2] + ".o")
            cmd = [cc, *STRICT_FLAGS, opt, "-c", folder / src, "-o", obj]
            r = _run(cmd)
            if r.returncode != 0:
                raise _compile_error(folder, cmd, r)
            objs.append(obj)
            tot["file"] += obj.stat().st_size
        tool = shutil.which("size")
        if tool:
            r = _run([tool, "-B", *objs])
            for line in r.stdout.splitlines()[1:]:
                parts = line.split()
                if len(parts) >= 3 and parts[0].isdigit():
                    tot["text"] += int(parts[0])
                    tot["data"] += int(parts[1])
                    tot["bss"] += int(parts[2])
        else:
            tot["text"] = tot["file"]
    return tot


def undefined_symbols(folder: str | Path, meta: dict | None = None,
                      cc: str | None = None) -> set[str]:
    """External symbols the exported objects need together (binutils ``nm``).

    Parameters
    ----------
    folder : path
        An export folder.
    meta : dict, optional
        Its ``export.json`` (read from ``folder`` when not given).
    cc : str, optional
        C compiler (default: :func:`require_compiler`).

    Returns
    -------
    set of str
        The C library functions the target must provide; empty when ``nm`` is missing.
    """
    folder = Path(folder)
    meta = meta or _meta(folder)
    cc = cc or require_compiler()
    nm = shutil.which("nm")
    if nm is None:
        return set()
    out: set[str] = set()
    defined: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        for src in (f"{meta['name']}.c", f"{meta['name']}_core.c"):
            obj = Path(tmp, src[:-2] + ".o")
            cmd = [cc, *STRICT_FLAGS, "-O2", "-c", folder / src, "-o", obj]
            r = _run(cmd)
            if r.returncode != 0:
                raise _compile_error(folder, cmd, r)
            out |= {ln.split()[-1] for ln in _run([nm, "-u", obj]).stdout.splitlines()
                    if ln.strip()}
            defined |= {ln.split()[-1] for ln in
                        _run([nm, "--defined-only", obj]).stdout.splitlines() if ln.strip()}
    return out - defined


class HostController:
    """The exported controller compiled for the host with the test harness (ctypes).

    Use :func:`compile_host` to build one.

    Parameters
    ----------
    lib : ctypes.CDLL
        The loaded shared library (export and harness).
    meta : dict
        The folder's ``export.json``.
    flags : tuple of str
        The flags it was compiled with (besides the strict ones).
    """

    def __init__(self, lib: ctypes.CDLL, meta: dict, flags: tuple[str, ...]):
        self._lib = lib
        self.meta = meta
        self.flags = flags
        name = meta["name"]
        dp = ctypes.POINTER(ctypes.c_double)
        self._run = getattr(lib, f"{name}_host_run")
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_long] + [dp] * 8
        self._time = getattr(lib, f"{name}_host_time_ns")
        self._time.restype = ctypes.c_double
        self._time.argtypes = [ctypes.c_long]
        sb = getattr(lib, f"{name}_host_state_bytes")
        sb.restype = ctypes.c_size_t
        self.state_bytes = int(sb())

    def __repr__(self):
        m = self.meta
        return (f"HostController({m['name']}: {m['precision']}, {m['n_joints']} joints, "
                f"flags {' '.join(self.flags)})")

    def run(self, theta, i_left, i_right, ref, xc=None):
        """Run ``init`` then one step per row of the inputs.

        Parameters
        ----------
        theta : array_like
            Measured joint angles [rad], steps x N.
        i_left, i_right : array_like
            Measured coil currents [A], steps x N each.
        ref : array_like
            Joint angle references [rad], steps x N.
        xc : array_like, optional
            Controller state (steps x NXC) written before each step (one-step
            comparisons); default: free running from ``init``.

        Returns
        -------
        duty : numpy.ndarray
            Duty cycles [1], steps x 2N (left coils, then right coils).
        xc_next : numpy.ndarray
            The state after each step, steps x NXC.
        aux : numpy.ndarray
            The logged signals of each step, steps x NAUX.
        """
        m = self.meta
        n, nx, na = m["n_joints"], m["nxc"], m["naux"]
        ins = [np.ascontiguousarray(np.asarray(a, dtype=float).reshape(-1, n))
               for a in (theta, i_left, i_right, ref)]
        steps = ins[0].shape[0]
        if any(a.shape[0] != steps for a in ins):
            raise ValueError("inputs must have the same number of rows")
        xin = None
        if xc is not None:
            xin = np.ascontiguousarray(np.asarray(xc, dtype=float).reshape(steps, nx))
        duty = np.zeros((steps, 2 * n))
        xo = np.zeros((steps, max(nx, 1)))
        ao = np.zeros((steps, max(na, 1)))
        dp = ctypes.POINTER(ctypes.c_double)

        def ptr(a):
            return None if a is None else a.ctypes.data_as(dp)

        rc = self._run(steps, *(ptr(a) for a in ins), ptr(xin), ptr(duty), ptr(xo), ptr(ao))
        if rc != 0:
            raise SpinectlError(f"{m['name']}_step failed at step {rc - 1}")
        return duty, xo[:, :nx], ao[:, :na]

    def time_per_step_ns(self, repeats: int = 5, target_s: float = 0.05) -> tuple[float, float]:
        """Host wall time per step over ``repeats`` batches.

        Parameters
        ----------
        repeats : int
            Number of timed batches.
        target_s : float
            Wall time of one batch [s] (about).

        Returns
        -------
        tuple of float
            (median, min) time per step [ns].
        """
        probe = max(self._time(2000), 1.0)
        reps = max(2000, int(target_s * 1e9 / probe))
        t = np.array([self._time(reps) for _ in range(repeats)])
        if np.any(t < 0):
            raise SpinectlError(f"{self.meta['name']}_step failed in the timing harness")
        return float(np.median(t)), float(np.min(t))


def compile_host(folder: str | Path, flags: tuple[str, ...] = ("-O2",),
                 cc: str | None = None) -> HostController:
    """Compile an export folder with the host harness into a shared library and load it.

    Parameters
    ----------
    folder : path
        An export folder.
    flags : tuple of str
        Flags besides the strict ones (``-std=c99 -Wall -Wextra -Werror``).
    cc : str, optional
        C compiler (default: :func:`require_compiler`).

    Returns
    -------
    HostController
    """
    folder = Path(folder)
    meta = _meta(folder)
    cc = cc or require_compiler()
    name = meta["name"]
    with tempfile.TemporaryDirectory() as tmp:
        harness = Path(tmp, f"{name}_host.c")
        harness.write_text(harness_source(name))
        lib = Path(tmp, f"lib{name}_host.so")
        cmd = [cc, *STRICT_FLAGS, *flags, "-fPIC", "-shared", f"-I{folder}", harness,
               folder / f"{name}.c", folder / f"{name}_core.c", "-o", lib, "-lm"]
        r = _run(cmd)
        if r.returncode != 0:
            raise _compile_error(folder, cmd, r)
        handle = ctypes.CDLL(str(lib))  # mapped: the file may go with the folder
    return HostController(handle, meta, tuple(flags))


_REF_FNS: dict = {}

