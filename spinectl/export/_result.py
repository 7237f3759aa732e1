"""What an export wrote and measured (:class:`ExportResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ExportResult:
    """What :func:`export_c` wrote and measured.

    Attributes
    ----------
    folder : Path
        The export folder.
    name : str
        Symbol and file prefix.
    precision : str
        ``double`` or ``single``.
    n, nxc, naux, npc : int
        Joints, controller state size, logged signals, embedded parameters.
    dt_s : float
        Call period of the step [s].
    source_bytes : dict
        Bytes of each generated .c/.h file.
    object_bytes : dict or None
        ``text``, ``data``, ``bss`` [bytes] of the objects compiled with ``-Os``.
    state_bytes : int or None
        ``sizeof`` the state struct on the host (all the RAM an instance needs).
    step_ns : float or None
        Host time per step [ns] (median over repeats), ``-O2``.
    check_error : float or None
        Max |duty_C - duty_CasADi| over the self-check run.
    check_steps : int
        Steps of the self-check run (0: not run).
    compiler : str or None
        The host compiler used (None: not built).
    """

    folder: Path
    name: str
    precision: str
    n: int
    nxc: int
    naux: int
    npc: int
    dt_s: float
    source_bytes: dict = field(default_factory=dict)
    object_bytes: dict | None = None
    state_bytes: int | None = None
    step_ns: float | None = None
    check_error: float | None = None
    check_steps: int = 0
    compiler: str | None = None

    def figures(self) -> list[str]:
        """Human-readable lines for the measured figures.

        Returns
        -------
        list of str
            Source bytes, then (when built) object code, state struct, time per step
            and the self-check error.
        """
        src = sum(self.source_bytes.values())
        lines = [f"source: {src} bytes ("
                 + ", ".join(f"{k} {v}" for k, v in self.source_bytes.items()) + ")"]
        if self.object_bytes:
            ob = self.object_bytes
            lines.append(f"object code ({Path(self.compiler or 'cc').name} -Os): "
                         f"text {ob['text']} B, data {ob['data']} B, bss {ob['bss']} B")
        if self.state_bytes is not None:
            lines.append(f"state struct (RAM per instance, host ABI): {self.state_bytes} B")
        if self.step_ns is not None:
            lines.append(f"host time per step ({Path(self.compiler or 'cc').name} -O2): "
                         f"{self.step_ns / 1e3:.3f} us for {self.n} joints")
        if self.check_error is not None:
            lines.append(f"self-check against the CasADi Function: max |duty error| "
                         f"{self.check_error:.2e} over {self.check_steps} steps")
        return lines

    def __str__(self):
        head = (f"{self.name} ({self.precision} precision, {self.n} joints, {self.nxc} states, "
                f"{self.npc} parameters, step every {self.dt_s * 1e6:g} us) in {self.folder}")
        return "\n".join([head] + ["  " + s for s in self.figures()])

    __repr__ = __str__

