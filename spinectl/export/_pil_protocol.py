"""The byte protocol between the host and the processor-in-the-loop firmware.

Every frame is a C struct on the target and a numpy structured dtype on the host, both
made from the same named field lists below (:func:`frame_fields`): the firmware's
``pil_protocol.h`` is rendered from them (:func:`c_structs`), and the host reads and
writes fields by name. The target reports ``sizeof`` of each struct in its first reply
(:class:`Hello`), which the host compares with the dtypes before any step.

The host writes a :data:`REQUEST` (an :class:`Op` and, for a step, the measurement and
references); the target answers a step with a :data:`STEP_REPLY` and the other
operations with a :data:`HELLO` (sizes, timer calibration, stack use).
"""

from __future__ import annotations

import enum

import numpy as np


class Op(enum.IntEnum):
    """What a request asks the firmware to do."""

    #: Reset the controller (``NAME_init``) and answer a :data:`HELLO`.
    INIT = 1
    #: One controller step on the request's measurement; answer a :data:`STEP_REPLY`.
    STEP = 2
    #: Answer a :data:`HELLO` (with the stack's high-water mark), then stop QEMU.
    FINISH = 3


class Status(enum.IntEnum):
    """The firmware's answer code (the ``status`` field of every reply)."""

    OK = 0
    #: ``NAME_step`` returned nonzero (the generated code reported an error).
    STEP_FAILED = 1
    #: The request's ``op`` is none of :class:`Op`.
    BAD_OP = 2


#: Magic word at the start of every frame ("SPIL", little-endian).
MAGIC = 0x4C495053


def frame_fields(n: int, naux: int) -> dict[str, list[tuple]]:
    """The fields of each frame, in order: ``(name, C type, numpy type, count)``.

    The 32-bit fields come first and in pairs, so that every ``double`` is 8-byte aligned
    without padding on both the ARM EABI and the host.

    Parameters
    ----------
    n : int
        Joints (length of each measured and commanded vector).
    naux : int
        Logged signals of the controller (``NAME_NAUX``).

    Returns
    -------
    dict
        ``{"pil_request": [...], "pil_step_reply": [...], "pil_hello": [...]}``.
    """
    u32, i32, f64 = ("uint32_t", "<u4"), ("int32_t", "<i4"), ("double", "<f8")
    return {
        "pil_request": [("magic", *u32, 1), ("op", *u32, 1), ("theta", *f64, n),
                        ("i_left", *f64, n), ("i_right", *f64, n), ("ref", *f64, n)],
        "pil_step_reply": [("magic", *u32, 1), ("status", *i32, 1), ("ticks", *u32, 1),
                           ("spare", *u32, 1), ("duty_left", *f64, n),
                           ("duty_right", *f64, n), ("aux", *f64, max(naux, 1))],
        "pil_hello": [("magic", *u32, 1), ("status", *i32, 1), ("request_bytes", *u32, 1),
                      ("step_reply_bytes", *u32, 1), ("hello_bytes", *u32, 1),
                      ("state_bytes", *u32, 1), ("empty_ticks", *u32, 1),
                      ("nop_ticks", *u32, 1), ("nop_count", *u32, 1),
                      ("stack_peak_bytes", *u32, 1), ("stack_bytes", *u32, 1),
                      ("spare", *u32, 1)],
    }


def dtypes(n: int, naux: int) -> dict[str, np.dtype]:
    """The host's numpy dtype of each frame of :func:`frame_fields`.

    Parameters
    ----------
    n : int
        Joints.
    naux : int
        Logged signals of the controller.

    Returns
    -------
    dict of numpy.dtype
        By struct name (``pil_request``, ``pil_step_reply``, ``pil_hello``).
    """
    out = {}
    for struct, fields in frame_fields(n, naux).items():
        out[struct] = np.dtype([(name, npt) if count == 1 and name not in _ARRAYS
                                else (name, npt, (count,))
                                for name, _, npt, count in fields])
    return out


#: Fields that are arrays whatever their length (a one-joint spine, one aux signal).
_ARRAYS = {"theta", "i_left", "i_right", "ref", "duty_left", "duty_right", "aux"}


def c_structs(n: int, naux: int) -> str:
    """The C ``typedef struct`` of each frame, for ``pil_protocol.h``.

    Parameters
    ----------
    n : int
        Joints.
    naux : int
        Logged signals of the controller.

    Returns
    -------
    str
        C declarations (``pil_request``, ``pil_step_reply``, ``pil_hello``) and the
        :class:`Op` and :class:`Status` values as macros.
    """
    lines = [f"#define PIL_MAGIC 0x{MAGIC:08X}u"]
    lines += [f"#define PIL_OP_{op.name} {op.value}" for op in Op]
    lines += [f"#define PIL_STATUS_{st.name} {st.value}" for st in Status]
    for struct, fields in frame_fields(n, naux).items():
        lines.append("typedef struct {")
        for name, ctype, _, count in fields:
            dim = f"[{count}]" if count != 1 or name in _ARRAYS else ""
            lines.append(f"  {ctype} {name}{dim};")
        lines.append(f"}} {struct};")
    return "\n".join(lines) + "\n"
