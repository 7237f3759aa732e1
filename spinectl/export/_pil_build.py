"""Cross-compilation of an exported controller into a processor-in-the-loop image.

The export's ``NAME.c`` and ``NAME_core.c`` are compiled unchanged for a Cortex-M4F
(``-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2`` with the export's
strict flags) and linked with the PIL firmware rendered from ``templates/pil``
(``startup.c.j2``, ``pil_main.c.j2``, ``pil_protocol.h.j2``, ``link.ld.j2``) for a board that
QEMU emulates (:data:`MPS2_AN386`). The image has no heap (the linker script defines
none, and no ``end`` symbol for ``_sbrk``) and no system calls besides semihosting.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import jinja2

from ..errors import SpinectlError
from ._host import STRICT_FLAGS
from ._pil_protocol import c_structs

#: Folder of the PIL firmware's sources and templates (package data).
PIL_TEMPLATE_DIR = Path(__file__).resolve().parents[1] / "templates" / "pil"

#: The Debian packages the PIL needs (a cross compiler, its C library and QEMU).
DEBIAN_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")

#: The one line that says how to get them.
INSTALL_HINT = ("the processor-in-the-loop run needs arm-none-eabi-gcc, newlib and "
                "qemu-system-arm: apt-get install --no-install-recommends "
                + " ".join(DEBIAN_PACKAGES))

#: Code generation flags of the target: Cortex-M4 with its single-precision FPU, hard
#: float calling convention (double arithmetic runs in libgcc's software routines).
TARGET_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")

#: Optimisation of the image (as the issue asks: what a firmware build would use).
OPT_FLAGS = ("-O2", "-ffunction-sections", "-fdata-sections")

#: Symbols whose presence in the image means heap use.
HEAP_SYMBOLS = frozenset({"malloc", "_malloc_r", "calloc", "_calloc_r", "realloc",
                          "_realloc_r", "free", "_free_r", "_sbrk", "_sbrk_r", "sbrk"})


class PILToolsMissing(SpinectlError, RuntimeError):
    """The cross compiler, its C library or QEMU is not installed."""


class PILBuildError(SpinectlError, RuntimeError):
    """The PIL image did not compile or link."""


@dataclass(frozen=True)
class Toolchain:
    """Paths of the programs the PIL runs.

    Parameters
    ----------
    gcc, size, nm : str
        ``arm-none-eabi-gcc``, ``arm-none-eabi-size``, ``arm-none-eabi-nm``.
    qemu : str
        ``qemu-system-arm``.
    """

    gcc: str
    size: str
    nm: str
    qemu: str


def find_tools() -> Toolchain | None:
    """The PIL's programs on ``PATH``, or None when one is missing (newlib included).

    Returns
    -------
    Toolchain or None
    """
    names = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "qemu-system-arm")
    paths = [shutil.which(n) for n in names]
    if any(p is None for p in paths):
        return None
    r = subprocess.run([paths[0], *TARGET_FLAGS, "--specs=nano.specs",
                        "-print-file-name=libc_nano.a"], capture_output=True, text=True)
    if r.returncode != 0 or not Path(r.stdout.strip()).is_absolute():  # no newlib
        return None
    return Toolchain(*paths)


def require_tools() -> Toolchain:
    """The PIL's programs, or :class:`PILToolsMissing` saying in one line what to install.

    Returns
    -------
    Toolchain
    """
    tools = find_tools()
    if tools is None:
        raise PILToolsMissing(INSTALL_HINT)
    return tools


@dataclass(frozen=True)
class Board:
    """A Cortex-M4F board that QEMU emulates, and the memory the image may use.

    Parameters
    ----------
    machine : str
        QEMU's ``-M`` name.
    timer_hz : float
        Clock of the CMSDK APB timer 0 (at 0x40000000) [Hz].
    flash_kb, ram_kb : int
        Sizes of the linker script's FLASH (at 0) and RAM (at 0x20000000) regions [KiB]:
        those of the module's microcontroller, so that an image too big for it fails to
        link (QEMU's memories are larger).
    stack_bytes : int
        Stack reserved at the end of RAM [bytes].
    """

    machine: str = "mps2-an386"
    timer_hz: float = 25e6
    flash_kb: int = 1024
    ram_kb: int = 128
    stack_bytes: int = 8192


#: ARM's MPS2 with the AN386 Cortex-M4 image: CMSDK timers at 25 MHz; regions sized like
#: an STM32F4 at 168 MHz (1 MiB flash, 128 KiB SRAM).
MPS2_AN386 = Board()

#: Host FIFO file names the firmware opens through semihosting (in QEMU's working folder).
FIFO_IN, FIFO_OUT = "pil.in", "pil.out"

#: NOPs of the firmware's calibration block (ticks per instruction).
NOP_COUNT = 1000


@dataclass
class PILImage:
    """A linked PIL image and what its build measured.

    Parameters
    ----------
    elf : Path
        The image.
    folder : Path
        The export folder it was built from.
    meta : dict
        The export's ``export.json``.
    board : Board
        The target.
    controller_bytes : dict
        ``text``, ``data``, ``bss`` [bytes] of the controller's objects (``NAME.o`` and
        ``NAME_core.o``, arm-none-eabi-size).
    image_bytes : dict
        ``text``, ``data``, ``bss`` [bytes] of the whole image (stack included in bss).
    flags : tuple of str
        Compiler flags of every object.
    linked_symbols : set of str
        Every symbol in the image.
    controller_needs : set of str
        What the controller's objects take from the C library and libgcc (``nm -u``):
        math functions, ``memset``, and the software double routines (``__aeabi_d*``)
        where it computes in double.
    """

    elf: Path
    folder: Path
    meta: dict
    board: Board
    controller_bytes: dict
    image_bytes: dict
    flags: tuple[str, ...]
    linked_symbols: set[str] = field(default_factory=set, repr=False)
    controller_needs: set[str] = field(default_factory=set)

    @property
    def heap_symbols(self) -> set[str]:
        """The allocator symbols linked into the image (empty: no heap use)."""
        return self.linked_symbols & HEAP_SYMBOLS

    @property
    def flash_bytes(self) -> int:
        """Flash of the image [bytes]: code, constants and the initial values of data."""
        return self.image_bytes["text"] + self.image_bytes["data"]

    @property
    def ram_bytes(self) -> int:
        """Static RAM of the image [bytes]: data, bss and the reserved stack."""
        return self.image_bytes["data"] + self.image_bytes["bss"]


def _run(cmd, what: str) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout or "").strip().splitlines()
        useful = [m for m in msg if not m.rstrip().endswith(":") and "collect2" not in m]
        first = next((m for m in useful if "undefined reference" in m or "overflowed" in m),
                     next((m for m in useful if "error" in m.lower()),
                          msg[0] if msg else f"exit {r.returncode}"))
        if "undefined reference" in first:  # the symbol, not the library's source path
            first = first[first.index("undefined reference"):]
        raise PILBuildError(f"{what}: {first.strip()}")
    return r


def berkeley_size(tool: str, paths) -> dict:
    """Summed ``text``, ``data``, ``bss`` [bytes] of objects or an image (``size -B``).

    Parameters
    ----------
    tool : str
        ``arm-none-eabi-size``.
    paths : sequence of path
        Object files or an ELF image.

    Returns
    -------
    dict
    """
    out = {"text": 0, "data": 0, "bss": 0}
    r = _run([tool, "-B", *paths], "arm-none-eabi-size")
    for line in r.stdout.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 3 and parts[0].isdigit():
            for key, v in zip(("text", "data", "bss"), parts[:3], strict=True):
                out[key] += int(v)
    return out


def _templates() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(PIL_TEMPLATE_DIR)),
                             autoescape=False, undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True)
    env.filters["g"] = lambda v: format(v, "g")
    return env


def firmware_sources(meta: dict, board: Board, build_dir: Path) -> list[Path]:
    """Write the PIL firmware's sources for the export ``meta`` into ``build_dir``.

    Parameters
    ----------
    meta : dict
        The export's ``export.json`` (name, joints, aux signals).
    board : Board
        The target.
    build_dir : Path
        Existing folder.

    Returns
    -------
    list of Path
        The C files to compile (``startup.c``, ``pil_main.c``); ``pil_protocol.h`` and
        ``link.ld`` are written beside them.
    """
    env = _templates()
    name = meta["name"]
    fields = dict(name=name, NAME=name.upper(), board=board.machine, timer_hz=board.timer_hz,
                  fifo_in=FIFO_IN, fifo_out=FIFO_OUT, nop_count=NOP_COUNT,
                  flash_kb=board.flash_kb, ram_kb=board.ram_kb, stack_bytes=board.stack_bytes,
                  structs=c_structs(meta["n_joints"], meta["naux"]))
    for out in ("startup.c", "pil_main.c", "pil_protocol.h", "link.ld"):
        (build_dir / out).write_text(env.get_template(out + ".j2").render(**fields))
    return [build_dir / "startup.c", build_dir / "pil_main.c"]


def read_export(folder: str | Path) -> dict:
    """The ``export.json`` of an export folder, or a one-line error.

    Parameters
    ----------
    folder : path
        A folder written by ``spinectl export-c``.

    Returns
    -------
    dict
    """
    folder = Path(folder)
    try:
        return json.loads((folder / "export.json").read_text())
    except FileNotFoundError:
        raise SpinectlError(f"{folder}: no export.json (not a spinectl export-c folder)") from None


def build_image(folder: str | Path, build_dir: str | Path, board: Board = MPS2_AN386,
                tools: Toolchain | None = None) -> PILImage:
    """Cross-compile the export in ``folder`` with the PIL firmware into an ELF image.

    Parameters
    ----------
    folder : path
        An export folder (``export.json``, ``NAME.h/.c``, ``NAME_core.h/.c``).
    build_dir : path
        Folder for the firmware sources, objects, ``image.elf`` and ``image.map``
        (created).
    board : Board
        The target (default :data:`MPS2_AN386`).
    tools : Toolchain, optional
        Default :func:`require_tools`.

    Returns
    -------
    PILImage
    """
    folder, build_dir = Path(folder), Path(build_dir)
    tools = tools or require_tools()
    meta = read_export(folder)
    name = meta["name"]
    build_dir.mkdir(parents=True, exist_ok=True)
    firmware = firmware_sources(meta, board, build_dir)
    flags = (*TARGET_FLAGS, *OPT_FLAGS, *STRICT_FLAGS)
    ctrl_objs, objs = [], []
    for src in [folder / f"{name}.c", folder / f"{name}_core.c", *firmware]:
        obj = build_dir / (src.stem + ".o")
        _run([tools.gcc, *flags, f"-I{folder}", f"-I{build_dir}", "-c", src, "-o", obj],
             f"{src.name} did not compile for {board.machine}")
        (ctrl_objs if src.parent == folder else objs).append(obj)
    elf = build_dir / "image.elf"
    _run([tools.gcc, *TARGET_FLAGS, "-O2", "-nostartfiles", "--specs=nano.specs",
          "-T", build_dir / "link.ld", "-Wl,--gc-sections", f"-Wl,-Map={build_dir / 'image.map'}",
          *objs, *ctrl_objs, "-lm", "-o", elf],
         f"the PIL image of {name} did not link for {board.machine} "
         f"({board.flash_kb} KiB flash, {board.ram_kb} KiB RAM, no heap)")
    return PILImage(elf, folder, meta, board, berkeley_size(tools.size, ctrl_objs),
                    berkeley_size(tools.size, [elf]), flags, _symbols(tools.nm, [elf]),
                    _symbols(tools.nm, ctrl_objs, "-u") - _symbols(tools.nm, ctrl_objs,
                                                                   "--defined-only"))


def _symbols(nm: str, paths, *opts: str) -> set[str]:
    """Symbol names ``nm`` lists for ``paths`` (with options such as ``-u``)."""
    r = _run([nm, *opts, *paths], "arm-none-eabi-nm")
    return {ln.split()[-1] for ln in r.stdout.splitlines()
            if ln.strip() and not ln.endswith(":")}
