"""Gain schedules designed and certified on the coupled spine, one tip load at a time.

Where a schedule is used (``spinectl.controllers``, the Fig 16 and Table III situations),
joint j's gains at angle theta act together with every other joint's gains at that
joint's own angle. So the design works on the whole spine:

1. **Upright.** All joints at 0: each joint's position PI is designed on the plant it
   sees with every other joint's loops closed (:func:`spinectl.gains._coupled.outer_plant`),
   joint after joint, until the gains settle (Gauss-Seidel sweeps). A held joint keeps
   its upright gains while another joint moves, so they are then scaled, joint by joint
   from the top, until the Fig 16 points at :data:`PROBES` pass as well.
2. **One joint at an angle** (Fig 16): joint j at grid angle theta_k, the others upright
   with their upright gains: joint j designed on its coupled plant.
3. **Certificate** (:func:`spinectl.gains._certificate.certify`) of every Fig 16 point and
   of every "all joints at theta_k" point (Table III). A failing point's position gains
   (the joint's at a Fig 16 point, every joint's at a Table III point) are scaled, by
   steps of ``backoff``, slower first (kp and, twice as fast in log, ki) and faster where
   that does not help, climbing the certificates' total shortfall until they pass: the speed
   gives way, not the stability. What bound each point is recorded; a point no scaling
   (within :data:`_KP_RANGE`, :data:`_KI_RANGE`) certifies keeps its most certified
   gains, or those of the angle next inwards where they do better, and is reported.

The inner loops keep their single-joint design (:func:`spinectl.gains.design_inner`): the
PI zero cancels the coil pole, which the coupling does not move.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ._certificate import PointCertificate, Requirements, certify
from ._coupled import CoupledPoint, outer_plant
from ._design import check_outer, design_outer

#: Gauss-Seidel sweeps of the upright design.
SWEEPS = 4

#: How far the certificate's search may scale a designed point's gains (ln kp, ln ki
#: factors): far enough to trade speed for margins, not so far that a joint is left
#: without position control where no scaling passes.
_KP_RANGE = (np.log(0.1), np.log(10.0))
_KI_RANGE = (np.log(0.01), np.log(10.0))


@dataclass
class LoadDesign:
    """Designs and certificates of one tip load (see :func:`design_load`).

    Attributes
    ----------
    outer, inner : list of list of PIDesign
        [joint][angle] designs; ``outer`` on the coupled plant.
    wc_target : ndarray (N, m)
        Crossover target each outer design was asked for [rad/s] (after backing off).
    fig16 : list of list of PointCertificate
        [joint][angle]: joint j at the angle, the others upright.
    table3 : list of PointCertificate
        [angle]: every joint at the angle.
    binding : ndarray (N, m) of str
        What limited each point: "" (the targets were met), or the failure that made its
        crossover back off, or that it still shows.
    """

    outer: list
    inner: list
    wc_target: np.ndarray
    fig16: list = field(default_factory=list)
    table3: list = field(default_factory=list)
    binding: np.ndarray | None = None

    def gains(self, k: int, upright: int, joint: int | None = None):
        """((2, N) outer, (2, N) inner) gains at angle index ``k`` for every joint, or for
        ``joint`` only with the others at the upright index."""
        n = len(self.outer)
        cols = [k if joint is None or j == joint else upright for j in range(n)]
        go = np.array([[self.outer[j][c].kp for j, c in enumerate(cols)],
                       [self.outer[j][c].ki for j, c in enumerate(cols)]])
        gi = np.array([[self.inner[j][c].kp for j, c in enumerate(cols)],
                       [self.inner[j][c].ki for j, c in enumerate(cols)]])
        return go, gi

    def certified(self, j: int, k: int) -> bool:
        """Both certificates of joint j's gains at angle k pass."""
        return self.fig16[j][k].passed and self.table3[k].passed


def _redesign(d: LoadDesign, lms, cp: CoupledPoint, j: int, k: int, upright: int, targets,
              also_open=()):
    go, gi = d.gains(k, upright, joint=j)
    plant = outer_plant(cp, go, gi, j, also_open)
    d.outer[j][k] = design_outer(lms[j][k], d.inner[j][k], targets,
                                 crossover_radps=float(d.wc_target[j, k]), plant=plant)


def _set(d: LoadDesign, joints, k: int, base: dict, fp: float, fi: float):
    """Position gains of ``joints`` at angle k: kp = fp x, ki = fi x their ``base``."""
    for j in joints:
        d.outer[j][k] = dataclasses.replace(base[j], kp=base[j].kp * fp, ki=base[j].ki * fi)


def _report(d: LoadDesign, lms, cp: CoupledPoint, joints, k: int, upright: int, targets,
            base: dict, fp: float, fi: float):
    """The scaled gains' reports redone on the coupled plant (see :func:`check_outer`)."""
    note = (f"position gains scaled (kp x{fp:.3g}, ki x{fi:.3g}) for the coupled-spine "
            "certificate")
    for j in joints:
        go, gi = d.gains(k, upright, joint=j if len(base) == 1 else None)
        o = base[j]
        d.outer[j][k] = check_outer(lms[j][k], outer_plant(cp, go, gi, j), o.kp * fp,
                                    o.ki * fi, o.target_crossover_radps, note, targets)
        d.wc_target[j, k] = o.target_crossover_radps * min(fp, 1.0)


def _search(d: LoadDesign, lms, cps, joints, k: int, upright: int, targets, req, check):
    """Scale the position gains of ``joints`` at angle k until ``check()`` (the
    certificates involved, as a list) all pass: a pattern search in (ln kp scale, ln ki
    scale) that climbs the certificates' total shortfall (the sum of their negative
    slacks), from steps of ``backoff`` down to a fifth of that; the best scaling is kept
    if none passes. Returns (certificates, binding note)."""
    base = {j: d.outer[j][k] for j in joints}
    certs = check()
    first = min(certs, key=lambda c: c.slack)
    if all(c.passed for c in certs):
        return certs, ""

    def score(cs):
        return np.inf if all(c.passed for c in cs) else _shortfall(cs)

    x = np.zeros(2)
    best = (score(certs), certs)
    step = abs(np.log(targets.backoff))
    while step > 0.2 * abs(np.log(targets.backoff)) and np.isfinite(best[0]):
        moved = False
        # slower first (both gains, then the integral gain alone), then faster
        for dx in ((-1, -2), (0, -2), (-1, 0), (1, 0), (1, 2), (0, 2)):
            y = x + step * np.asarray(dx, float)
            if not (_KP_RANGE[0] <= y[0] <= _KP_RANGE[1]
                    and _KI_RANGE[0] <= y[1] <= _KI_RANGE[1]):
                continue
            _set(d, joints, k, base, *np.exp(y))
            cs = check()
            sc = score(cs)
            if sc > best[0]:
                x, best, moved = y, (sc, cs), True
                break
        if not moved:
            step *= 0.5
    fp, fi = np.exp(x)
    if np.allclose(x, 0.0):
        for j in joints:
            d.outer[j][k] = base[j]
        return best[1], ""
    _report(d, lms, cps, joints, k, upright, targets, base, fp, fi)
    return best[1], f"{_summary(first)} (kp x{fp:.3g}, ki x{fi:.3g})"


def _repair(d: LoadDesign, fig16, table3, upright: int, quick, binding) -> None:
    """Outwards from upright, an angle where a certificate is still unstable takes the
    gains of the angle next inwards (of the unstable joints, or of every joint where all
    joints at the angle are unstable) when that leaves fewer unstable systems there."""
    n, m = len(d.outer), len(d.outer[0])
    for k in sorted(range(m), key=lambda q: abs(q - upright)):
        if k == upright:
            continue
        inward = k - 1 if k > upright else k + 1
        certs = [d.table3[k]] + [d.fig16[j][k] for j in range(n)]
        if all(c.stable for c in certs):
            continue
        joints = (range(n) if not d.table3[k].stable
                  else [j for j in range(n) if not d.fig16[j][k].stable])
        own = {j: d.outer[j][k] for j in joints}
        for j in joints:
            d.outer[j][k] = d.outer[j][inward]
        new = [quick(table3[k], d.gains(k, upright))] + [
            quick(fig16[j][k], d.gains(k, upright, j)) for j in range(n)]
        if sum(not c.stable for c in new) < sum(not c.stable for c in certs):
            d.table3[k] = new[0]
            for j in range(n):
                d.fig16[j][k] = new[1 + j]
            for j in joints:
                binding[j, k] = "gains of the next angle inwards (stability)"
        else:
            for j in joints:
                d.outer[j][k] = own[j]


#: Where the upright gains are also checked (fractions of the largest grid angle): a held
#: joint keeps its upright gains while the others move, so they must hold there too.
PROBES = (0.65, 0.85)


def _robust_upright(d: LoadDesign, lms, fig16, up: CoupledPoint, upright: int, targets,
                    req: Requirements, quick) -> str:
    """Scale the upright position gains, one joint at a time from the top, until the
    upright point and the Fig 16 points at :data:`PROBES` (each moved joint designed
    there on its coupled plant, the others at their upright gains) all pass or no scaling
    does better. The grid is symmetric and so is the spine: one side is probed. Returns
    the binding note ("" if nothing was scaled)."""
    n, m = len(d.outer), len(d.outer[0])
    probes = sorted({upright + int(round(f * (m - 1 - upright))) for f in PROBES} - {upright})

    def check():
        for j in range(n):
            for k in probes:
                d.outer[j][k] = d.outer[j][upright]
                _redesign(d, lms, fig16[j][k], j, k, upright, targets)
        return [quick(up, d.gains(upright, upright))] + [
            quick(fig16[j][k], d.gains(k, upright, j)) for j in range(n) for k in probes]

    if not probes or all(c.passed for c in check()):
        return ""
    notes = []
    for j in reversed(range(n)):
        certs, note = _search(d, lms, up, [j], upright, upright, targets, req, check)
        if note:
            notes.append(f"held-joint check, joint {j + 1}: {note}")
        if all(c.passed for c in certs):
            break
    return "; ".join(notes)


def _shortfall(certs) -> float:
    """The certificates' total shortfall, the sum of their negative slacks (0 when all pass):
    any failing certificate that improves counts, and none may get worse unnoticed."""
    return float(sum(min(c.slack, 0.0) for c in certs))


def _summary(c: PointCertificate) -> str:
    return c.failures[0].split(" joint")[0].split(" <")[0] if c.failures else ""


def design_load(lms, inner: list, fig16: list, table3: list, upright: int, targets,
                req: Requirements, tick=None) -> LoadDesign:
    """Coupled design and certificate of one tip load.

    Parameters
    ----------
    lms : list of list of LoopModel
        [joint][angle] single-joint loop models (joint j at the angle, others upright).
    inner : list of list of PIDesign
        [joint][angle] inner-loop designs.
    fig16 : list of list of CoupledPoint
        [joint][angle] the spine with joint j at the angle, the others upright.
    table3 : list of CoupledPoint
        [angle] every joint at the angle.
    upright : int
        Index of the angle 0 in the grid.
    targets : GainTargets
    req : Requirements
    tick : callable, optional
        Called with the number of points finished (progress).

    Returns
    -------
    LoadDesign
    """
    n, m = len(lms), len(lms[0])
    wc = np.array([[targets.outer_crossover_radps[lms[j][0].plant.joint]] * m
                   for j in range(n)], float)
    d = LoadDesign([[None] * m for _ in range(n)], inner, wc)
    binding = np.full((n, m), "", dtype=object)
    up = table3[upright]

    def quick(cp, gains):  # the searches' certificate: the disk margin's lower bound
        return certify(cp, *gains, req, exact_disk=False)

    # 1. upright: the position loops closed one after the other from the base (joint j
    # designed with joints > j open), then Gauss-Seidel sweeps with every other loop
    # closed; backed off until certified
    for j in range(n):
        d.outer[j][upright] = design_outer(lms[j][upright], inner[j][upright], targets)
    for j in range(n):
        _redesign(d, lms, up, j, upright, upright, targets, also_open=range(j + 1, n))
    for _ in range(SWEEPS):
        before = np.array(d.gains(upright, upright)[0])
        for j in range(n):
            _redesign(d, lms, up, j, upright, upright, targets)
        if np.allclose(before, d.gains(upright, upright)[0], rtol=1e-3, atol=0):
            break
    (cert_up,), note = _search(d, lms, up, range(n), upright, upright, targets, req,
                               lambda: [quick(up, d.gains(upright, upright))])
    robust = _robust_upright(d, lms, fig16, up, upright, targets, req, quick)
    cert_up = quick(up, d.gains(upright, upright))
    binding[:, upright] = "; ".join(x for x in (note, robust) if x)
    if tick:
        tick(n)

    # 2. one joint at each other angle, the others upright, on its coupled plant
    for j in range(n):
        for k in range(m):
            if k != upright:
                d.outer[j][k] = d.outer[j][upright]
                _redesign(d, lms, fig16[j][k], j, k, upright, targets)
    # 3. certificates, backing off the failing points
    d.fig16 = [[cert_up if k == upright else quick(fig16[j][k], d.gains(k, upright, j))
                for k in range(m)] for j in range(n)]
    d.table3 = [cert_up if k == upright else quick(table3[k], d.gains(k, upright))
                for k in range(m)]
    for k in sorted(range(m), key=lambda q: abs(q - upright)):  # outwards from upright
        if k == upright:
            continue
        inward = k - 1 if k > upright else k + 1
        for j in range(n):
            # joint j's gains at angle k also act in Table III at k: both are checked
            (d.fig16[j][k], d.table3[k]), binding[j, k] = _search(
                d, lms, fig16[j][k], [j], k, upright, targets, req,
                lambda j=j, k=k: [quick(fig16[j][k], d.gains(k, upright, j)),
                                  quick(table3[k], d.gains(k, upright))])
            if not d.fig16[j][k].passed:  # the gains of the angle next inwards, if better
                own = d.outer[j][k]
                d.outer[j][k] = d.outer[j][inward]
                c = quick(fig16[j][k], d.gains(k, upright, j))
                c3 = quick(table3[k], d.gains(k, upright))
                if _shortfall((c, c3)) > _shortfall((d.fig16[j][k], d.table3[k])):
                    d.fig16[j][k], d.table3[k] = c, c3
                    binding[j, k] = "gains of the next angle inwards"
                else:
                    d.outer[j][k] = own
        if not d.table3[k].passed or any(not d.fig16[j][k].passed for j in range(n)):
            d.table3[k] = quick(table3[k], d.gains(k, upright))
            certs, note = _search(
                d, lms, table3[k], list(range(n)), k, upright, targets, req,
                lambda k=k: [quick(table3[k], d.gains(k, upright))]
                + [quick(fig16[j][k], d.gains(k, upright, j)) for j in range(n)])
            d.table3[k] = certs[0]
            for j in range(n):
                d.fig16[j][k] = certs[1 + j]
                if note:
                    binding[j, k] = "table3 " + note
        if tick:
            tick(n)
    _repair(d, fig16, table3, upright, quick, binding)
    # the final gains certified with the exact disk margin
    d.table3 = [certify(table3[k], *d.gains(k, upright), req) for k in range(m)]
    d.fig16 = [[d.table3[upright] if k == upright else
                certify(fig16[j][k], *d.gains(k, upright, j), req) for k in range(m)]
               for j in range(n)]
    for j in range(n):
        for k in range(m):
            if not d.certified(j, k):
                fails = d.fig16[j][k].failures or tuple(f"table3: {f}"
                                                        for f in d.table3[k].failures)
                binding[j, k] = "NOT certified: " + "; ".join(fails)
    d.binding = binding
    return d
