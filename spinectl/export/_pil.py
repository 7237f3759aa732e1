"""Processor-in-the-loop runs: the exported controller on an emulated Cortex-M4F, the plant
on the host.

:func:`run_pil` cross-compiles an export folder (:func:`~._pil_build.build_image`),
starts it under QEMU (:class:`~._pil_session.PILSession`) and runs a scenario with the
project's compiled plant on the host stepping one plant sample per controller call
(:func:`spinectl.controllers.run` with :class:`PILController`, a Python-side
controller): every sample the host sends the sensed measurement and the reference and
receives the duties the target computed, with the instructions the step took. The
measurements the target saw are then replayed through the same C compiled for the host
(:func:`~._host.compile_host`), and, given the controller object, the scenario is also run
with the controller on the host (the simulator) for the closed-loop comparison.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..codegen import compiler as _host_compiler
from ..model import Spine
from ..params import SpineParams
from ..scenarios import Scenario
from ..simulate import PyController, SimResult
from ._host import compile_host
from ._pil_build import MPS2_AN386, Board, PILImage, Toolchain, build_image, require_tools
from ._pil_session import ICOUNT_SHIFT, Hello, PILSession

#: Default clock of the module's microcontroller [MHz] (an STM32F4-class Cortex-M4F).
CLOCK_MHZ = 168.0


class PILController(PyController):
    """The controller running on the target, stepped every plant sample.

    Records what it sent and received, so that the run can be replayed on the host.

    Parameters
    ----------
    session : PILSession
        A started session.
    name : str
        Label of the run's result.
    """

    preview = 1

    def __init__(self, session: PILSession, name: str):
        self.session = session
        self.name = name
        self.dt_s = float(session.image.meta["dt_s"])
        self._log: dict[str, list] = {}

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Reset the target's controller (``NAME_init``) and the records.

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector.
        """
        self.session.reset()
        self._log = {k: [] for k in ("theta", "i_left", "i_right", "ref", "duty_left",
                                     "duty_right", "aux", "ticks")}

    def step(self, t: float, meas: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        """One step on the target.

        Parameters
        ----------
        t : float
            Time [s].
        meas : numpy.ndarray
            ``[theta, i_left, i_right]`` after the sensors (3N).
        ref : numpy.ndarray
            The reference, shape (1, N) [rad].

        Returns
        -------
        u : numpy.ndarray
            Duties ``[left (N), right (N)]``.
        info : dict
            ``ticks``: timer ticks across the step.
        """
        n = self.session.n
        sent = {"theta": meas[:n], "i_left": meas[n:2 * n], "i_right": meas[2 * n:3 * n],
                "ref": np.asarray(ref, dtype=float).reshape(-1, n)[0]}
        rep = self.session.step(**sent)
        for key, v in sent.items():
            self._log[key].append(np.array(v, dtype=float))
        for key in ("duty_left", "duty_right", "aux", "ticks"):
            self._log[key].append(np.array(rep[key]))
        return np.concatenate([rep["duty_left"], rep["duty_right"]]), {"ticks": int(rep["ticks"])}

    def records(self) -> dict[str, np.ndarray]:
        """What was sent and received, one row per step.

        Returns
        -------
        dict of numpy.ndarray
            ``theta``, ``i_left``, ``i_right``, ``ref`` (steps x N), ``duty_left``,
            ``duty_right`` (steps x N), ``aux`` (steps x NAUX), ``ticks`` (steps).
        """
        out = {k: np.array(v) for k, v in self._log.items()}
        out["aux"] = out["aux"][:, :int(self.session.naux)]
        return out


@dataclass
class PILRun:
    """One processor-in-the-loop run and what it measured.

    Parameters
    ----------
    pil : SimResult
        The closed loop with the controller on the target (its table has the controller's
        logged signals and ``pil_instructions``, the instructions of each step).
    host : SimResult or None
        The same scenario with the controller on the host (the simulator).
    image : PILImage
        The image (sizes, flags).
    start, end : Hello
        The firmware's report after reset and at the end (stack high-water mark).
    records : dict
        Measurements sent and duties received per step (:meth:`PILController.records`).
    duty_host_c : numpy.ndarray or None
        Duties of the same C compiled for the host on the same measurements, steps x 2N.
    icount_shift : int
        ``-icount shift`` of the run.
    clock_mhz : float
        Clock of the module's microcontroller for the time per step [MHz].
    """

    pil: SimResult
    host: SimResult | None
    image: PILImage
    start: Hello
    end: Hello
    records: dict
    duty_host_c: np.ndarray | None
    icount_shift: int
    clock_mhz: float = CLOCK_MHZ

    @property
    def ticks_per_instruction(self) -> float:
        """Timer ticks per instruction under ``-icount`` (timer clock x ``2**shift`` ns)."""
        return self.image.board.timer_hz * 2.0 ** self.icount_shift * 1e-9

    @property
    def resolution_instructions(self) -> float:
        """Resolution of an instruction count: one timer tick [instructions]."""
        return 1.0 / self.ticks_per_instruction

    @property
    def instructions(self) -> np.ndarray:
        """Instructions of each ``NAME_step`` call (with the call itself), the cost of the
        timer reads around it subtracted."""
        ticks = self.records["ticks"].astype(float) - self.start.empty_ticks
        return ticks / self.ticks_per_instruction

    @property
    def calibration_instructions(self) -> float:
        """Instructions the firmware's NOP block reads as (the block holds
        ``start.nop_count`` NOPs and nothing else between the timer reads)."""
        return (self.start.nop_ticks - self.start.empty_ticks) / self.ticks_per_instruction

    def instruction_stats(self) -> dict:
        """``min``, ``median``, ``max`` instructions per step over the run."""
        ins = self.instructions
        return {"min": float(ins.min()), "median": float(np.median(ins)),
                "max": float(ins.max())}

    def step_time_us(self, clock_mhz: float | None = None) -> dict:
        """Time per step at ``clock_mhz`` at one instruction per cycle [us]: a lower bound
        (a Cortex-M4's loads, divisions, FPU and flash wait states take more cycles).

        Parameters
        ----------
        clock_mhz : float, optional
            Default :attr:`clock_mhz`.

        Returns
        -------
        dict
            ``min``, ``median``, ``max`` [us].
        """
        f = clock_mhz or self.clock_mhz
        return {k: v / f for k, v in self.instruction_stats().items()}

    @property
    def duty_pil(self) -> np.ndarray:
        """Duties the target computed, steps x 2N (left coils, then right coils)."""
        return np.hstack([self.records["duty_left"], self.records["duty_right"]])

    @property
    def duty_error(self) -> float | None:
        """Largest absolute duty difference against the host-compiled C on the same measurements
        [1, of full duty] (None without a host compiler)."""
        if self.duty_host_c is None:
            return None
        return float(np.max(np.abs(self.duty_pil - self.duty_host_c)))

    def angle_error_deg(self) -> float | None:
        """Largest joint angle difference against the host run [deg] (None without one)."""
        if self.host is None:
            return None
        n = self.image.meta["n_joints"]
        cols = [f"theta{j + 1}_rad" for j in range(n)]
        a, b = self.pil.data[cols].to_numpy(), self.host.data[cols].to_numpy()
        m = min(len(a), len(b))
        return float(np.rad2deg(np.max(np.abs(a[:m] - b[:m]))))


def _host_replay(folder: Path, rec: dict) -> np.ndarray | None:
    """Duties of the export compiled for the host, on the measurements the target saw."""
    if _host_compiler() is None:
        return None
    host = compile_host(folder, ("-O2",))
    duty, _, _ = host.run(rec["theta"], rec["i_left"], rec["i_right"], rec["ref"])
    return duty


def _annotate(res: SimResult, rec: dict, meta: dict, instructions: np.ndarray) -> None:
    """Add the controller's logged signals (named as the simulator names them) and the
    instructions per step to the PIL run's table."""
    d = res.data
    steps = len(d)
    names = meta.get("aux_names") or [f"aux{k + 1}" for k in range(meta["naux"])]
    extra = {name: rec["aux"][:steps, k] for k, name in enumerate(names)}
    extra["pil_instructions"] = instructions[:steps]
    res.data = d.assign(**extra)


def run_pil(folder: str | Path, model: Spine, scenario: Scenario, controller=None, *,
            params: SpineParams | None = None, build_dir: str | Path | None = None,
            board: Board = MPS2_AN386, tools: Toolchain | None = None,
            icount_shift: int = ICOUNT_SHIFT, clock_mhz: float = CLOCK_MHZ,
            progress: bool = False) -> PILRun:
    """Run ``scenario`` with the exported controller in ``folder`` on the emulated MCU.

    Parameters
    ----------
    folder : path
        A folder written by ``spinectl export-c`` (:func:`~._export.export_c`).
    model : Spine
        The plant.
    scenario : Scenario
        References, disturbances, tip load.
    controller : ExportableController, optional
        The controller the folder was exported from: the scenario then also runs with it
        on the host (the simulator), for :meth:`PILRun.angle_error_deg` and the metrics.
    params : SpineParams, optional
        The plant's numeric parameters (default the model's).
    build_dir : path, optional
        Where the firmware sources, objects and image go (default: a temporary folder).
    board : Board
        The target.
    tools : Toolchain, optional
        Default :func:`~._pil_build.require_tools`.
    icount_shift : int
        ``-icount shift`` (``2**shift`` ns per instruction).
    clock_mhz : float
        Clock of the module's microcontroller [MHz], for the time per step.
    progress : bool
        Progress bar over the steps.

    Returns
    -------
    PILRun
    """
    from .. import controllers

    folder = Path(folder)
    tools = tools or require_tools()
    par = params or model.params
    with tempfile.TemporaryDirectory(prefix="spinectl-pil-build-") as tmp:
        image = build_image(folder, Path(build_dir) if build_dir else Path(tmp), board, tools)
        with PILSession(image, tools, icount_shift) as session:
            ctrl = PILController(session, f"{image.meta['controller']}-pil")
            res = controllers.run(model, scenario, ctrl, par, native=True, progress=progress)
            end = session.finish()
            start = session.hello
    rec = ctrl.records()
    host = (controllers.run(model, scenario, controller, par, native=True)
            if controller is not None else None)
    run = PILRun(res, host, image, start, end, rec, _host_replay(folder, rec),
                 int(icount_shift), float(clock_mhz))
    _annotate(res, rec, image.meta, run.instructions)
    return run
