"""Compiled calls addressed by the names of their CasADi Functions' inputs and outputs,
and the links between them (one call's outputs read in place as another's inputs).

A link is declared by a name that must be an output of the source Function and an
input of the destination one: a renamed output breaks the build (:func:`link` raises),
never the numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..codegen import CCall


class NamedCall:
    """A :class:`spinectl.codegen.CCall` whose buffers are looked up by name.

    Parameters
    ----------
    f : casadi.Function
        The Function (named inputs and outputs).
    threads : int
        OpenMP threads of its maps.

    Attributes
    ----------
    f : casadi.Function
    call : CCall
    """

    def __init__(self, f: ca.Function, threads: int = 1):
        self.f = f
        self.call = CCall(f, threads=threads)

    def inp(self, name: str) -> np.ndarray:
        """The buffer of input ``name`` (KeyError naming the Function otherwise)."""
        return self.call.inputs[_index(self.f, name, "in")]

    def out(self, name: str) -> np.ndarray:
        """The buffer of output ``name`` (KeyError naming the Function otherwise)."""
        return self.call.outputs[_index(self.f, name, "out")]

    def bind(self, name: str, array: np.ndarray) -> None:
        """Read input ``name`` from ``array`` (see :meth:`CCall.bind`)."""
        self.call.bind(_index(self.f, name, "in"), array)

    def __call__(self) -> None:
        self.call()


def _index(f: ca.Function, name: str, kind: str) -> int:
    names = f.name_in() if kind == "in" else f.name_out()
    if name not in names:
        raise KeyError(f"{f.name()} has no {kind}put named {name!r} (it has {names})")
    return names.index(name)


@dataclass(frozen=True)
class Copy:
    """A link whose sparsity patterns differ: ``dst[:] = 0; dst[index] = src``."""

    name: str
    src: np.ndarray
    dst: np.ndarray
    index: np.ndarray

    def __call__(self) -> None:
        self.dst.fill(0.0)
        self.dst[self.index] = self.src


def projector(out_sp: ca.Sparsity, in_sp: ca.Sparsity) -> np.ndarray | None:
    """Indices ``j`` such that ``dense_in[j] = out_nz`` maps an output's nonzeros onto an
    input's (None when the patterns are equal: the buffer can be shared).

    Raises
    ------
    ValueError
        When the output has entries outside the input's pattern.
    """
    if out_sp == in_sp:
        return None
    rows, cols = out_sp.get_triplet()
    lin = np.asarray(in_sp.get_nz(list(rows), list(cols)), dtype=int)
    if np.any(lin < 0):
        raise ValueError("an output has entries outside the input it is linked to")
    return lin


def link(src: NamedCall, dst: NamedCall, names: tuple[str, ...]) -> list[Copy]:
    """Link the outputs ``names`` of ``src`` to the inputs of the same names of ``dst``:
    shared buffers where the sparsity patterns agree, else a :class:`Copy` to run after
    each call of ``src`` (returned).

    Raises
    ------
    KeyError
        When a name is not an output of ``src`` or not an input of ``dst``.
    ValueError
        When the shapes differ.
    """
    copies = []
    for name in names:
        o, i = _index(src.f, name, "out"), _index(dst.f, name, "in")
        sp_o, sp_i = src.f.sparsity_out(o), dst.f.sparsity_in(i)
        if sp_o.shape != sp_i.shape:
            raise ValueError(f"{src.f.name()}.{name} is {sp_o.shape}, {dst.f.name()}.{name} "
                             f"{sp_i.shape}")
        proj = projector(sp_o, sp_i)
        if proj is None:
            dst.bind(name, src.out(name))
        else:
            copies.append(Copy(name, src.out(name), dst.inp(name), proj))
    return copies
