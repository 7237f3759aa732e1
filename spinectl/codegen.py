"""Compile CasADi Functions to native code with the system C compiler, cached on disk.

:func:`compiled` generates C for a Function, builds a shared library once (keyed
by a hash of the C source, so a changed model recompiles and an unchanged one
loads instantly) and returns it as a CasADi ``external``. Without a C compiler,
or with ``SPINECTL_COMPILE=0``, the Function is returned as it is and runs in
CasADi's virtual machine: slower, same numbers (to rounding: the build uses this
CPU's instruction set, see :func:`default_flags`).

:class:`CCall` calls such a library through ctypes on numpy buffers (no CasADi
matrices in between, a few microseconds a call); :func:`build_library` builds any C
source the same way (cached by a hash of source, flags and libraries).

Maps built with ``f.map(n, "openmp")`` inside a Function run on ``threads``
OpenMP threads when compiled with ``threads > 1`` (the count is written into the
generated loop, so ``OMP_NUM_THREADS`` does not change it); a compiler without
OpenMP builds the same code serial. Idle OpenMP threads spin only briefly before
they sleep (``GOMP_SPINCOUNT`` = 10000 unless set): a controller calls its parallel
Function once a sample, and a long spin would keep the other core busy between calls
for no gain (measured: the same wall time at a third of the CPU time).
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

_LOADED: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Where compiled libraries live: ``$SPINECTL_CACHE`` or ``~/.cache/spinectl``,
    created readable and writable by its owner only.

    Returns
    -------
    Path
    """
    d = Path(os.environ.get("SPINECTL_CACHE", Path.home() / ".cache" / "spinectl"))
    if not d.is_dir():
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def _digest(path: Path) -> str:
    """SHA-256 of a file's content (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _trusted(lib: Path) -> bool:
    """True when a cached library may be loaded: it is this user's, no other user may
    write it or its folder, and its content has the SHA-256 recorded when it was built
    (``NAME.so.sha256`` beside it). Anything else is rebuilt, never loaded."""
    side = lib.with_name(lib.name + ".sha256")
    try:
        uid = os.getuid() if hasattr(os, "getuid") else None
        for p in (lib, lib.parent):
            st = p.stat()
            if uid is not None and st.st_uid != uid:
                return False
            if st.st_mode & 0o022 and p == lib:
                return False
        return side.read_text().strip() == _digest(lib)
    except OSError:
        return False


def compiler() -> str | None:
    """The C compiler in use (``$CC``, else cc or gcc on PATH), or None."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def compile_enabled() -> bool:
    """True when native compilation is on (a compiler exists and SPINECTL_COMPILE != 0)."""
    return os.environ.get("SPINECTL_COMPILE", "1") != "0" and compiler() is not None


_OMP_LOOP = "#pragma omp parallel for"


def compiled(f: ca.Function, flags: tuple[str, ...] | None = None,
             threads: int = 1) -> ca.Function:
    """Return ``f`` compiled to a shared library (cached), or ``f`` itself as a fallback.

    ``flags`` default to :func:`default_flags`. With ``threads > 1`` its OpenMP maps
    run on that many threads (``-fopenmp``).

    Parameters
    ----------
    f : casadi.Function
        The Function to generate C code for.
    flags : tuple of str, optional
        C compiler flags; :func:`default_flags` by default.
    threads : int
        OpenMP threads of the Function's maps (``-fopenmp`` when > 1 and available).

    Returns
    -------
    casadi.Function
        The compiled Function (``casadi.external``), or ``f`` without a compiler.
    """
    lib = library_path(f, flags, threads)
    if lib is None:
        return f
    key = str(lib)
    if key not in _LOADED:
        _LOADED[key] = ca.external(f.name(), key)
    return _LOADED[key]


def library_path(f: ca.Function, flags: tuple[str, ...] | None = None,
                 threads: int = 1) -> Path | None:
    """The shared library of ``f`` as :func:`compiled` builds it (built once, cached), or
    None without a compiler. Its entry point is CasADi's C API: ``name(arg, res, iw, w,
    mem)`` with ``name_work`` giving the work sizes (see :class:`CCall`).

    Parameters
    ----------
    f : casadi.Function
        The Function to generate C code for.
    flags : tuple of str, optional
        C compiler flags; :func:`default_flags` by default.
    threads : int
        OpenMP threads of the Function's maps (``-fopenmp`` when > 1 and available).

    Returns
    -------
    pathlib.Path or None
        Path of the shared library in :func:`cache_dir`, or None.
    """
    if not compile_enabled():
        return None
    flags = default_flags() if flags is None else tuple(flags)
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{f.name()}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, cname).read_text()
    if threads > 1 and _OMP_LOOP in src:
        src = src.replace(_OMP_LOOP, f"{_OMP_LOOP} num_threads({int(threads)})")
        if _openmp():
            flags = (*flags, "-fopenmp")
            os.environ.setdefault("GOMP_SPINCOUNT", "10000")  # read when libgomp loads
    return build_library(f.name(), src, flags)


class CCall:
    """A compiled Function called through ctypes on numpy buffers (no CasADi matrices).

    ``inputs[i]`` and ``outputs[i]`` are float64 arrays of the nonzeros of input/output
    i (CasADi's column-major order), allocated once; write the inputs in place (or
    :meth:`bind` an input to another array, e.g. an output of another call) and call.
    The call costs a few microseconds against tens for a CasADi Function call with
    its conversions. Raises RuntimeError when the Function cannot be compiled.
    """

    def __init__(self, f: ca.Function, threads: int = 1):
        import ctypes

        import numpy as np

        path = library_path(f, threads=threads)
        if path is None:
            raise RuntimeError(f"{f.name()}: no C compiler, cannot call it through ctypes")
        self.name = f.name()
        self._lib = ctypes.CDLL(str(path))
        fn = getattr(self._lib, f.name())
        work = getattr(self._lib, f.name() + "_work")
        ll = ctypes.c_longlong
        sz = [ll() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ll)] * 4
        if work(*sz) != 0:
            raise RuntimeError(f"{f.name()}_work failed")
        n_arg, n_res, n_iw, n_w = (v.value for v in sz)
        self.inputs = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outputs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = (ctypes.c_void_p * max(n_arg, f.n_in()))()
        self._res = (ctypes.c_void_p * max(n_res, f.n_out()))()
        for i, a in enumerate(self.inputs):
            self._arg[i] = a.ctypes.data
        for i, a in enumerate(self.outputs):
            self._res[i] = a.ctypes.data
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        fn.restype = ctypes.c_int
        self._fn = fn
        self._args = (self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, 0)

    def bind(self, i: int, array) -> None:
        """Read input ``i`` from ``array`` (float64, contiguous, the input's nonzeros; kept
        alive by the caller) instead of :attr:`inputs` ``[i]``.

        Parameters
        ----------
        i : int
            Index of the Function input.
        array : numpy.ndarray
            float64, C-contiguous, with as many values as the input has nonzeros.

        Raises
        ------
        ValueError
            When ``array`` has another dtype, layout or size.
        """
        if array.dtype != float or not array.flags.c_contiguous or array.size != \
                self.inputs[i].size:
            raise ValueError(f"{self.name}: input {i} needs {self.inputs[i].size} contiguous "
                             "float64 values")
        self.inputs[i] = array
        self._arg[i] = array.ctypes.data

    def __call__(self) -> None:
        if self._fn(*self._args) != 0:
            raise RuntimeError(f"{self.name}: evaluation failed")


def build_library(name: str, src: str, flags: tuple[str, ...] | None = None,
                  libs: tuple[str, ...] = ()) -> Path | None:
    """Build the C source ``src`` into a shared library in the cache (once; keyed by a
    hash of the source, flags, libraries and, for native builds, the CPU) and return its
    path, or None (with a warning) when the compiler fails. ``libs`` are extra compiler
    arguments after the source (``-L``, ``-l``, ``-I``, rpath).

    Parameters
    ----------
    name : str
        Base name of the library file (and of the C file compiled).
    src : str
        The C source.
    flags : tuple of str, optional
        Compiler flags; :func:`default_flags` by default.
    libs : tuple of str
        Extra compiler arguments placed after the source file.

    Returns
    -------
    pathlib.Path or None
        Path of the shared library, or None when compilation failed.
    """
    flags = default_flags() if flags is None else tuple(flags)
    host = _host() if _NATIVE in flags else ""  # native code runs on this CPU model only
    key = hashlib.sha256((src + " ".join(flags) + " ".join(libs) + host).encode()).hexdigest()[:20]
    lib = cache_dir() / f"{name}_{key}.so"
    if lib.exists() and not _trusted(lib):
        if lib.with_name(lib.name + ".sha256").exists():
            warnings.warn(f"{lib}: not the library that was built here (content hash or owner "
                          "differs); rebuilding it", stacklevel=3)
        lib.unlink()
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
            c_file = Path(tmp, f"{name}.c")
            c_file.write_text(src)
            out = Path(tmp, lib.name)
            cmd = [compiler(), *flags, "-shared", "-fPIC", str(c_file), "-o", str(out), *libs,
                   "-lm"]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                warnings.warn(f"C compilation of {name} failed, using the CasADi VM: "
                              f"{r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}",
                              stacklevel=3)
                return None
            side = Path(tmp, lib.name + ".sha256")
            side.write_text(_digest(out) + "\n")
            os.replace(side, lib.with_name(lib.name + ".sha256"))
            os.replace(out, lib)  # atomic: a concurrent build never sees half a library
    return lib


def parallel_map(f: ca.Function, n: int, threads: int) -> ca.Function:
    """``f.map(n)``, parallel over ``threads`` OpenMP threads once :func:`compiled` with
    the same ``threads`` (serial in CasADi's VM).

    Parameters
    ----------
    f : casadi.Function
        The Function to map.
    n : int
        Number of evaluations (columns) of the map.
    threads : int
        Number of threads; 1 or fewer gives a serial map.

    Returns
    -------
    casadi.Function
        The mapped Function.
    """
    if threads <= 1:
        return f.map(n)
    # CasADi's own build has no OpenMP and warns (on stderr, from C++) that the VM evaluates
    # the map serially; that is expected here: the compiled code is the parallel one
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        return f.map(n, "openmp")
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


_NATIVE = "-march=native"
_FLAGS: list[tuple[str, ...]] = []


def default_flags() -> tuple[str, ...]:
    """``-O2``, plus ``-march=native`` where the compiler accepts it (the vector
    instructions of this CPU: the controller's preparation runs about a fifth faster).
    The cache key of a native build names the CPU, so a cache shared between machines
    never loads code built for another processor."""
    if not _FLAGS:
        _FLAGS.append(("-O2", _NATIVE) if _builds(_NATIVE) else ("-O2",))
    return _FLAGS[0]


@functools.cache
def _host() -> str:
    """The CPU model and its instruction-set flags (what ``-march=native`` builds for)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
        lines = [ln for ln in info.splitlines() if ln.startswith(("model name", "flags"))]
        return "\n".join(dict.fromkeys(lines))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _builds(flag: str, src: str = "double f(double x) { return 2 * x; }\n") -> bool:
    """True when the C compiler builds and links ``src`` as a shared library with ``flag``."""
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp, "t.c")
        c_file.write_text(src)
        cmd = [compiler(), flag, "-shared", "-fPIC", str(c_file), "-o", str(Path(tmp, "t.so"))]
        return subprocess.run(cmd, capture_output=True).returncode == 0


_OPENMP: list[bool] = []


def _openmp() -> bool:
    """True when the C compiler builds and links OpenMP code (checked once)."""
    if not _OPENMP:
        _OPENMP.append(_builds("-fopenmp", "#include <omp.h>\n"
                               "int f(void) { return omp_get_max_threads(); }\n"))
    return _OPENMP[0]
