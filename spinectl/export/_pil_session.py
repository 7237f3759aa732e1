"""A PIL image running under QEMU, driven frame by frame from the host.

:class:`PILSession` starts ``qemu-system-arm`` on a :class:`~._pil_build.PILImage` with
semihosting (the firmware opens two host FIFOs, :data:`~._pil_build.FIFO_IN` and
:data:`~._pil_build.FIFO_OUT`, in QEMU's working folder) and ``-icount shift=N`` (every
instruction advances the virtual clock by ``2**N`` ns, so the board's timer counts
instructions). Each :meth:`PILSession.step` writes one request and reads one reply.
"""

from __future__ import annotations

import os
import select
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SpinectlError
from ._pil_build import FIFO_IN, FIFO_OUT, PILImage, Toolchain, require_tools
from ._pil_protocol import MAGIC, Op, Status, dtypes

#: Default ``-icount shift``: ``2**8`` = 256 ns of virtual time per instruction, so the 25 MHz
#: timer (40 ns per tick) ticks 6.4 times per instruction.
ICOUNT_SHIFT = 8


class PILError(SpinectlError, RuntimeError):
    """QEMU stopped, timed out or answered what the protocol does not expect."""


@dataclass(frozen=True)
class Hello:
    """The firmware's answer to :attr:`Op.INIT` and :attr:`Op.FINISH`.

    Parameters
    ----------
    state_bytes : int
        ``sizeof(NAME_state)`` on the target [bytes].
    empty_ticks : int
        Timer ticks between two back-to-back reads of the timer (the reads' own cost).
    nop_ticks : int
        Timer ticks across :attr:`nop_count` NOPs (with the reads).
    nop_count : int
        NOPs of the calibration block.
    stack_peak_bytes : int
        Deepest stack use since reset [bytes] (painted-stack high-water mark).
    stack_bytes : int
        Stack reserved by the linker script [bytes].
    """

    state_bytes: int
    empty_ticks: int
    nop_ticks: int
    nop_count: int
    stack_peak_bytes: int
    stack_bytes: int

    @property
    def ticks_per_instruction(self) -> float:
        """Timer ticks per executed instruction, measured on the NOP block."""
        return (self.nop_ticks - self.empty_ticks) / self.nop_count


class PILSession:
    """QEMU running a PIL image; a context manager (QEMU is stopped on exit).

    Parameters
    ----------
    image : PILImage
        The linked image.
    tools : Toolchain, optional
        Default :func:`~._pil_build.require_tools`.
    icount_shift : int
        ``-icount shift``: ``2**shift`` ns of virtual time per instruction (0..10).
    timeout_s : float
        Longest wait for one reply [s] (wall time).
    """

    def __init__(self, image: PILImage, tools: Toolchain | None = None,
                 icount_shift: int = ICOUNT_SHIFT, timeout_s: float = 30.0):
        if not 0 <= int(icount_shift) <= 10:
            raise SpinectlError(f"icount_shift: expected 0..10, got {icount_shift}")
        self.image = image
        self.tools = tools or require_tools()
        self.icount_shift = int(icount_shift)
        self.timeout_s = float(timeout_s)
        meta = image.meta
        self.n = int(meta["n_joints"])
        self.naux = int(meta["naux"])
        self._dt = dtypes(self.n, self.naux)
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._proc: subprocess.Popen | None = None
        self._fds: tuple[int, int] | None = None
        self._request = np.zeros((), self._dt["pil_request"])
        self._request["magic"] = MAGIC
        self.hello: Hello | None = None

    @property
    def command(self) -> list[str]:
        """The QEMU command line."""
        return [self.tools.qemu, "-M", self.image.board.machine, "-nodefaults",
                "-display", "none", "-monitor", "none", "-serial", "none",
                "-semihosting-config", "enable=on,target=native",
                "-icount", f"shift={self.icount_shift},align=off,sleep=off",
                "-kernel", str(self.image.elf)]

    @property
    def ns_per_instruction(self) -> float:
        """Virtual time per instruction under ``-icount`` [ns]."""
        return float(2 ** self.icount_shift)

    def __enter__(self) -> PILSession:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> Hello:
        """Start QEMU, open the channel and reset the controller.

        Returns
        -------
        Hello
            The firmware's sizes and timer calibration.
        """
        self._tmp = tempfile.TemporaryDirectory(prefix="spinectl-pil-")
        run = Path(self._tmp.name)
        for f in (FIFO_IN, FIFO_OUT):
            os.mkfifo(run / f)
        # O_RDWR: opening a FIFO so never blocks, whether or not QEMU has opened it yet
        self._fds = (os.open(run / FIFO_IN, os.O_RDWR), os.open(run / FIFO_OUT, os.O_RDWR))
        self._log = open(run / "qemu.log", "w+b")  # noqa: SIM115 - closed in close()
        self._proc = subprocess.Popen(self.command, cwd=run, stdin=subprocess.DEVNULL,
                                      stdout=self._log, stderr=subprocess.STDOUT)
        self.hello = self.reset()
        return self.hello

    def reset(self) -> Hello:
        """Reset the controller (``NAME_init``) and check the frame sizes.

        Returns
        -------
        Hello
        """
        hello = self._hello(Op.INIT)
        return hello

    def step(self, theta, i_left, i_right, ref) -> np.void:
        """One controller step on the target.

        Parameters
        ----------
        theta, i_left, i_right, ref : array_like
            Measured angles [rad], coil currents [A] and references [rad], N each.

        Returns
        -------
        numpy.void
            The reply: fields ``status``, ``ticks``, ``duty_left``, ``duty_right``,
            ``aux`` (:func:`~._pil_protocol.frame_fields`).
        """
        req = self._request
        req["op"] = Op.STEP
        req["theta"], req["i_left"], req["i_right"], req["ref"] = theta, i_left, i_right, ref
        self._write(req.tobytes())
        rep = np.frombuffer(self._read(self._dt["pil_step_reply"].itemsize),
                            self._dt["pil_step_reply"])[0]
        self._check(rep, "step")
        return rep

    def finish(self) -> Hello:
        """Ask for the final figures (stack high-water mark) and let QEMU exit.

        Returns
        -------
        Hello
        """
        hello = self._hello(Op.FINISH)
        try:
            rc = self._proc.wait(timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            raise PILError(f"QEMU did not exit after the last frame ({self.timeout_s:g} "
                           "s)") from None
        if rc != 0:
            raise PILError(f"QEMU exited with status {rc} after the last frame: {self._tail()}")
        return hello

    def close(self) -> None:
        """Stop QEMU (if still running) and remove the FIFOs."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for fd in self._fds or ():
            os.close(fd)
        self._fds = None
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def _hello(self, op: Op) -> Hello:
        req = self._request
        req["op"] = op
        self._write(req.tobytes())
        dt = self._dt["pil_hello"]
        rep = np.frombuffer(self._read(dt.itemsize), dt)[0]
        self._check(rep, op.name.lower())
        for struct, key in (("pil_request", "request_bytes"),
                            ("pil_step_reply", "step_reply_bytes"), ("pil_hello", "hello_bytes")):
            if int(rep[key]) != self._dt[struct].itemsize:
                raise PILError(f"frame {struct}: the target's is {int(rep[key])} bytes, the "
                               f"host's {self._dt[struct].itemsize} (firmware and host disagree)")
        return Hello(**{f: int(rep[f]) for f in Hello.__dataclass_fields__})

    def _check(self, rep: np.void, what: str) -> None:
        if int(rep["magic"]) != MAGIC:
            raise PILError(f"{what}: reply without the frame magic (channel out of step)")
        status = Status(int(rep["status"]))
        if status is not Status.OK:
            raise PILError(f"{what}: the target answered {status.name}")

    def _write(self, data: bytes) -> None:
        if self._proc is None or self._proc.poll() is not None:
            raise PILError(f"QEMU is not running: {self._tail()}")
        os.write(self._fds[0], data)

    def _read(self, size: int) -> bytes:
        buf = bytearray()
        deadline = time.monotonic() + self.timeout_s
        fd = self._fds[1]
        while len(buf) < size:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if ready:
                buf += os.read(fd, size - len(buf))
                continue
            if self._proc.poll() is not None:
                raise PILError(f"QEMU exited with status {self._proc.returncode} before "
                               f"replying: {self._tail()}")
            if time.monotonic() > deadline:
                raise PILError(f"no reply from the target within {self.timeout_s:g} s")
        return bytes(buf)

    def _tail(self) -> str:
        if getattr(self, "_log", None) is None:
            return "(no log)"
        self._log.flush()
        self._log.seek(0)
        lines = self._log.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else "no output"
