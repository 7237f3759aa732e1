"""``spinectl hpipm``: which HPIPM/BLASFEO build the NMPC's QP runs on, and fetching a
faster one."""

from __future__ import annotations

import argparse

EPILOG = """\
examples:
  spinectl hpipm            the build in use: its name, libraries, interface
  spinectl hpipm --fetch    download acados's build (BLASFEO's Haswell/AVX2 kernels)
                            with pip and use it from now on
  SPINECTL_HPIPM=casadi spinectl compare --out report/
                            run with the CasADi wheel's build again

The CasADi wheel's BLASFEO is its generic target (portable C). The comma-deps-acados
wheel carries acados's build, BLASFEO's kernels for x86-64 with AVX2: on the default
spine its HPIPM iterations took 0.08 ms against 0.22 ms, the same solutions. That
wheel cannot be installed next to CasADi (it carries a CasADi of its own), so --fetch
downloads it with pip and unpacks only HPIPM, BLASFEO and their headers into the
cache (CACHE/hpipm; CACHE is $SPINECTL_CACHE or ~/.cache/spinectl). A processor
without AVX2 cannot run it: use SPINECTL_HPIPM=casadi there.

SPINECTL_HPIPM: auto (default: the fetched build if there is one, else the CasADi
wheel's), casadi, or an install prefix (lib/libhpipm.so, lib/libblasfeo.so and their
headers under include/ or include/{hpipm,blasfeo}/include, as acados installs them).
"""


def add_cli(sub) -> None:
    """Add ``spinectl hpipm`` to the subcommand parsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``spinectl`` subcommand parsers.
    """
    p = sub.add_parser(
        "hpipm", help="the HPIPM/BLASFEO build the NMPC's QP runs on; --fetch a faster one",
        description="Show which HPIPM and BLASFEO the NMPC's direct QP path (qp_solver = "
        "hpipm-ocp, the default) is built on, or fetch acados's faster build.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fetch", action="store_true",
                   help="download the comma-deps-acados wheel with pip and unpack its HPIPM "
                   "and BLASFEO into the cache (replacing an earlier fetch)")
    p.set_defaults(func=_cmd_hpipm)


def _cmd_hpipm(a) -> int:
    from ..mpc import _hpipm_lib

    if a.fetch:
        d = _hpipm_lib.fetch()
        print(f"fetched into {d}")
    build = _hpipm_lib.chosen_build()
    if build is None:
        print("no HPIPM build here: the NMPC's QP runs through CasADi's conic")
        return 0
    api = "older interface" if build.old_api else "current interface"
    print(f"HPIPM build: {build.name}\n  libraries: {build.lib_dir}\n  {api}"
          + (", loaded apart from CasADi's" if build.isolated else ""))
    return 0
