"""Text transforms of C code: number literals and arrays for the embedded parameters,
``(void)`` marks for the unused parameters of CasADi's generated functions, the float
rewrite of single-precision code and the work sizes from the generated header."""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np

from ..errors import ConfigError

#: Precision name -> C type of ``casadi_real``.
PRECISIONS = {"double": "double", "single": "float"}

def _c_number(v: float, suffix: str = "") -> str:
    if math.isnan(v):
        raise ConfigError("controller parameters: NaN cannot be exported")
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    s = repr(float(v))
    return (s if any(c in s for c in ".eE") else s + ".0") + suffix


def _c_array(values, per_line: int = 4, suffix: str = "") -> str:
    vals = ([_c_number(v, suffix) for v in np.asarray(values, dtype=float).ravel()]
            or ["0.0" + suffix])
    rows = [", ".join(vals[k:k + per_line]) for k in range(0, len(vals), per_line)]
    return ",\n".join("  " + r for r in rows)


_DEF_RE = re.compile(r"^[A-Za-z_][^;#=]*\(([^()]*)\)\s*\{\s*$")


def _mark_unused_parameters(src: str) -> str:
    """Add ``(void)p;`` for every parameter a generated top-level function never uses.

    CasADi emits function definitions on one line starting in column 0 and closes
    them with ``}`` in column 0; parameters such as ``mem`` or ``iw`` are often unused,
    which ``-Wextra -Werror`` rejects.
    """
    lines = src.split("\n")
    out = []
    k = 0
    while k < len(lines):
        line = lines[k]
        m = _DEF_RE.match(line)
        if not m:
            out.append(line)
            k += 1
            continue
        end = k + 1
        while end < len(lines) and lines[end].rstrip() != "}":
            end += 1
        body = "\n".join(lines[k + 1:end])
        names = []
        for par in m.group(1).split(","):
            par = par.strip()
            if not par or par == "void":
                continue
            ident = re.findall(r"[A-Za-z_]\w*", par)
            if ident:
                names.append(ident[-1])
        out.append(line)
        for nm in names:
            if not re.search(rf"\b{re.escape(nm)}\b", body):
                out.append(f"  (void){nm};")
        k += 1
    return "\n".join(out)


#: C99 <math.h> functions that have a float variant (name + "f").
_MATH_FUNCS = ("sqrt", "fabs", "fmin", "fmax", "fmod", "floor", "ceil", "round", "trunc",
               "exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "pow", "hypot", "cbrt",
               "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
               "asinh", "acosh", "atanh", "erf", "erfc", "copysign", "fdim", "fma")
_MATH_CALL = re.compile(rf"\b({'|'.join(_MATH_FUNCS)})(\s*\()")
_FLOAT_LITERAL = re.compile(
    r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_NOT_CODE = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\])*"', re.DOTALL)


def _to_single(src: str) -> str:
    """Make generated single-precision code compute in float throughout.

    CasADi writes constants as double literals (``2.*a11``) and calls the double
    ``<math.h>`` functions even with ``casadi_real = float``, so parts of the step would
    run in double (software-emulated on a microcontroller with a single-precision FPU).
    Outside comments and strings, floating literals get an ``f`` suffix (those outside
    the float range stay as they are) and math calls their float variants (``sqrtf``).
    """
    def literal(m):
        v = abs(float(m.group(1)))
        if v != 0 and not (1.2e-38 < v < 3.4e38):
            return m.group(1)
        return m.group(1) + "f"

    def code(seg):
        return _MATH_CALL.sub(r"\1f\2", _FLOAT_LITERAL.sub(literal, seg))

    out, pos = [], 0
    for m in _NOT_CODE.finditer(src):
        out.append(code(src[pos:m.start()]))
        out.append(m.group(0))
        pos = m.end()
    out.append(code(src[pos:]))
    return "".join(out)



def _work_sizes(header: str, fname: str, f: ca.Function) -> dict:
    """Work-vector sizes of the generated code from CasADi's ``FNAME_SZ_*`` macros (they
    can be smaller than the VM's ``Function.sz_w()``: generated code keeps scalars in
    local variables); the Function's own sizes where a macro is missing."""
    out = {"arg": f.sz_arg(), "res": f.sz_res(), "iw": f.sz_iw(), "w": f.sz_w()}
    for key in out:
        m = re.search(rf"^#define {re.escape(fname)}_SZ_{key.upper()} (\d+)\s*$", header,
                      re.MULTILINE)
        if m:
            out[key] = int(m.group(1))
    return out

