"""Write the default schedules shipped in ``data/schedules`` (run after changing the
design code or the shipped spine): ``python -m spinectl.gains._ship``."""

from __future__ import annotations

from ..params import load_params
from ._default import default_gain_schedule
from ._files import design_key, shipped_folder, write_schedule_files
from ._targets import NAMES, GainTargets


def main() -> None:
    """Design (or take from the cache) every architecture's default schedule and write
    them with their keys."""
    p = load_params()
    t = GainTargets.from_params(p)
    for arch in NAMES:
        sch = default_gain_schedule(p, arch)
        write_schedule_files(sch, shipped_folder(arch), design_key(p, arch, t))
        print(f"{arch}: {len(sch.failing())} failing check points of {len(sch.certificate)}, "
              f"envelope +-{min(sch.envelope_deg(v) for v in sch.loads_kg):.2f} deg; wrote "
              f"{shipped_folder(arch)}")


if __name__ == "__main__":
    main()
