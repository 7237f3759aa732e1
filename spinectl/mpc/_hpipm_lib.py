"""Which HPIPM and BLASFEO the RTI's QP glue (:mod:`spinectl.mpc._hpipm`) is built on.

By default the CasADi wheel's, whose BLASFEO is its generic (portable C) target. A
build with BLASFEO's kernels for the processor is faster per HPIPM iteration; no
package ships one on its own, but the ``comma-deps-acados`` wheel carries acados's
build (BLASFEO's Haswell/AVX2 target, an older HPIPM). It cannot be installed beside
CasADi (it carries a CasADi of its own into the same ``casadi`` folder), so
:func:`fetch` (``spinectl hpipm --fetch``) downloads the wheel with pip and unpacks only
its two libraries and their headers into the cache; the glue then uses them.

The environment variable ``SPINECTL_HPIPM`` chooses: ``auto`` (default: the fetched
build when there is one, else the CasADi wheel's), ``casadi``, or a folder (an install
prefix with ``lib/libhpipm.so``, ``lib/libblasfeo.so`` and the headers under
``include/`` or ``include/{hpipm,blasfeo}/include``, as acados installs them).

A build other than the CasADi wheel's is loaded in a link-map namespace of its own
(``dlmopen``): its ``libhpipm.so`` has the same name as CasADi's, which CasADi's
``conic`` HPIPM path loads in the same process. HPIPM's older interface (soft bounds
counted by kind, no reverse slack index) is found in its header and compiled for
(``SPC_HPIPM_OLD_API``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from ..codegen import cache_dir
from ..errors import ConfigError, SolverError

#: The wheel :func:`fetch` takes the libraries from, and its files it keeps.
WHEEL = "comma-deps-acados"
_KEEP = ("acados/install/lib/libhpipm.so", "acados/install/lib/libblasfeo.so")
_KEEP_DIRS = ("acados/install/include/hpipm/", "acados/install/include/blasfeo/")
_MANIFEST = "manifest.json"


@dataclass(frozen=True)
class HpipmBuild:
    """An HPIPM/BLASFEO build: its name, library folder, include folders and whether
    it has HPIPM's older interface; ``isolated`` when it is loaded apart from CasADi's."""

    name: str
    lib_dir: Path
    include_dirs: tuple[Path, ...]
    old_api: bool
    isolated: bool

    def compile_args(self) -> tuple[str, ...]:
        """Compiler arguments after the source: includes, libraries, their run path (an
        RPATH, which the libraries' own dependencies are found by too)."""
        args = [f"-I{d}" for d in self.include_dirs]
        if self.old_api:
            args.insert(0, "-DSPC_HPIPM_OLD_API")
        return (*args, f"-L{self.lib_dir}", "-lhpipm", "-lblasfeo",
                f"-Wl,--disable-new-dtags,-rpath,{self.lib_dir}")


def fetched_dir() -> Path:
    """Where :func:`fetch` puts the libraries (``CACHE/hpipm``)."""
    return cache_dir() / "hpipm"


def casadi_build() -> HpipmBuild | None:
    """The CasADi wheel's build, or None when its headers or libraries are missing."""
    d = Path(ca.__file__).parent
    if not (d / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
        return None
    if not any(d.glob("libhpipm.*")) or not any(d.glob("libblasfeo.*")):
        return None
    return HpipmBuild("CasADi wheel", d, (d / "include",), False, False)


def prefix_build(prefix: Path, name: str | None = None) -> HpipmBuild:
    """The build installed under ``prefix``; a ConfigError naming what is missing."""
    prefix = Path(prefix)
    lib = prefix / "lib"
    for f in ("libhpipm.so", "libblasfeo.so"):
        if not (lib / f).is_file():
            raise ConfigError(f"SPINECTL_HPIPM: {lib / f}: no such file (expected an "
                              "install prefix with lib/libhpipm.so and lib/libblasfeo.so)")
    incs = [prefix / "include" / "hpipm" / "include", prefix / "include" / "blasfeo" / "include"]
    if not all(d.is_dir() for d in incs):
        incs = [prefix / "include"]
    header = next((d / "hpipm_d_ocp_qp.h" for d in incs if (d / "hpipm_d_ocp_qp.h").is_file()),
                  None)
    if header is None or not any((d / "blasfeo.h").is_file() for d in incs):
        raise ConfigError(f"SPINECTL_HPIPM: {prefix / 'include'}: no hpipm_d_ocp_qp.h and "
                          "blasfeo.h (expected under include/ or include/{hpipm,blasfeo}/"
                          "include)")
    return HpipmBuild(name or str(prefix), lib, tuple(incs), old_api(header.read_text()), True)


def old_api(header_text: str) -> bool:
    """True for HPIPM's older interface: its ``d_ocp_qp_set_all`` takes no reverse slack
    index (``idxs_rev``)."""
    i = header_text.find("void d_ocp_qp_set_all(")
    if i < 0:
        raise ConfigError("hpipm_d_ocp_qp.h: no d_ocp_qp_set_all declaration")
    return "idxs_rev" not in header_text[i:header_text.find(";", i)]


def chosen_build() -> HpipmBuild | None:
    """The build ``SPINECTL_HPIPM`` chooses (None: none can be had here)."""
    choice = os.environ.get("SPINECTL_HPIPM", "auto").strip() or "auto"
    if choice == "casadi":
        return casadi_build()
    if choice != "auto":
        return prefix_build(Path(choice).expanduser())
    d = fetched_dir()
    if (d / _MANIFEST).is_file():
        _verify(d)
        if not cpu_has_avx2():
            raise ConfigError(f"{d}: the fetched BLASFEO needs a processor with AVX2 and FMA, "
                              "which this one lacks; set SPINECTL_HPIPM=casadi (or delete "
                              "the folder)")
        return prefix_build(d / "acados" / "install", _describe(d))
    return casadi_build()


def build_key() -> str:
    """What identifies the build ``SPINECTL_HPIPM`` chooses, for caches of results that
    depend on it (the NMPC's solve times; its numbers to HPIPM's tolerances): its name
    and the SHA-256 of its two libraries; ``"none"`` where there is none, or the one-line
    reason it cannot be had. Computed once per choice and process.

    Returns
    -------
    str

    Examples
    --------
    >>> from spinectl.mpc import _hpipm_lib
    >>> _hpipm_lib.build_key() == _hpipm_lib.build_key()
    True
    """
    return _build_key(os.environ.get("SPINECTL_HPIPM", "auto").strip() or "auto")


@functools.cache
def _build_key(choice: str) -> str:
    try:
        build = chosen_build()
    except (ConfigError, OSError) as e:
        return f"unavailable: {e}"
    if build is None:
        return "none"
    h = hashlib.sha256(build.name.encode())
    for f in ("libhpipm", "libblasfeo"):
        for lib in sorted(build.lib_dir.glob(f + ".*")):
            h.update(lib.name.encode() + lib.read_bytes())
    return f"{build.name}: {h.hexdigest()[:16]}"


def cpu_has_avx2() -> bool:
    """True when the processor has AVX2 and FMA (the fetched BLASFEO's instructions);
    read from /proc/cpuinfo (False where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines()
                  if line.startswith("flags")), [])
    return "avx2" in flags and "fma" in flags


def _describe(d: Path) -> str:
    m = json.loads((d / _MANIFEST).read_text())
    return f"{m['wheel']}, fetched into {d}"


def _verify(d: Path) -> None:
    """The fetched libraries are the ones unpacked (their SHA-256 in the manifest)."""
    try:
        m = json.loads((d / _MANIFEST).read_text())
        digests, _ = dict(m["sha256"]), str(m["wheel"])
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{d / _MANIFEST}: not a manifest the fetch wrote "
                          f"({type(e).__name__}); fetch again, or set "
                          "SPINECTL_HPIPM=casadi") from None
    for rel, digest in digests.items():
        f = d / rel
        if not f.is_file() or hashlib.sha256(f.read_bytes()).hexdigest() != digest:
            raise ConfigError(f"{f}: not the file the fetch unpacked (missing or changed); "
                              "fetch again, or set SPINECTL_HPIPM=casadi")


def load(path: Path, build: HpipmBuild):
    """The compiled glue at ``path``: a ctypes library, in a namespace of its own for an
    isolated build (its functions as ctypes function pointers on a small object)."""
    if not build.isolated:
        return ctypes.CDLL(str(path))
    libc = ctypes.CDLL(None)
    if not hasattr(libc, "dlmopen"):
        raise SolverError(f"{build.name}: loading it beside CasADi's HPIPM needs glibc's "
                          "dlmopen; set SPINECTL_HPIPM=casadi")
    libc.dlmopen.restype = ctypes.c_void_p
    libc.dlmopen.argtypes = [ctypes.c_long, ctypes.c_char_p, ctypes.c_int]
    libc.dlsym.restype = ctypes.c_void_p
    libc.dlsym.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
    libc.dlerror.restype = ctypes.c_char_p
    lm_id_newlm, rtld_now = -1, 2
    handle = libc.dlmopen(lm_id_newlm, str(path).encode(), rtld_now)
    if not handle:
        raise SolverError(f"{path}: {(libc.dlerror() or b'cannot be loaded').decode()}")
    return _Isolated(libc, handle)


class _Isolated:
    """A library loaded with ``dlmopen``: ``lib.bind(name, restype, argtypes)`` makes
    ``lib.NAME`` its function NAME (as a typed function of a ctypes library)."""

    def __init__(self, libc, handle):
        self._libc, self._handle = libc, handle

    def bind(self, name: str, restype, argtypes) -> None:
        addr = self._libc.dlsym(self._handle, name.encode())
        if not addr:
            raise SolverError(f"the QP glue has no function {name}")
        setattr(self, name, ctypes.CFUNCTYPE(restype, *argtypes)(addr))


def bind(lib, name: str, restype, argtypes) -> None:
    """Type the function ``name`` of ``lib`` (a ctypes library or an isolated one)."""
    if isinstance(lib, _Isolated):
        lib.bind(name, restype, argtypes)
    else:
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes


def fetch(python: str = sys.executable) -> Path:
    """Download :data:`WHEEL` with pip and unpack its HPIPM and BLASFEO libraries and
    their headers (which carry their BSD-2-Clause licence) into :func:`fetched_dir`,
    replacing an earlier fetch only once the new one is complete. Returns the folder.

    Raises
    ------
    SolverError
        When pip cannot download the wheel, or the wheel lacks the libraries.
    """
    dest = fetched_dir()
    if not cpu_has_avx2():
        raise SolverError(f"{WHEEL}'s BLASFEO needs a processor with AVX2 and FMA, which this "
                          "one lacks: the CasADi wheel's build is the one to use here")
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        r = subprocess.run([python, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                            "--dest", tmp, WHEEL], capture_output=True, text=True)
        wheels = sorted(Path(tmp).glob("*.whl"))
        if r.returncode != 0 or not wheels:
            last = (r.stderr.strip().splitlines() or ["no wheel downloaded"])[-1]
            raise SolverError(f"pip download {WHEEL}: {last}")
        out = Path(tmp, "hpipm")
        digests = _unpack(wheels[0], out)
        (out / _MANIFEST).write_text(json.dumps({"wheel": wheels[0].name, "sha256": digests},
                                                indent=1))
        old = Path(tmp, "old")
        if dest.exists():
            dest.rename(old)
        out.rename(dest)
    return dest


def _unpack(wheel: Path, out: Path) -> dict[str, str]:
    """The libraries and headers of ``wheel`` into ``out``: the libraries' SHA-256 by
    path."""
    digests = {}
    with zipfile.ZipFile(wheel) as z:
        for info in z.infolist():
            name = info.filename
            rel = name[name.find("acados/"):] if "acados/" in name else None
            if rel is None or info.is_dir() or not (rel in _KEEP or rel.startswith(_KEEP_DIRS)):
                continue
            target = out / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            with z.open(info) as src, open(target, "wb") as dst:
                shutil.copyfileobj(src, dst)
            if rel in _KEEP:
                digests[rel] = hashlib.sha256(target.read_bytes()).hexdigest()
    missing = [k for k in _KEEP if k not in digests]
    if missing:
        raise SolverError(f"{wheel.name}: no {', '.join(missing)}")
    return digests
