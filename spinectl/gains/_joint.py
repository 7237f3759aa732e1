"""Every joint's position gains tuned together against the coupled spine, one tip load at a
time (fixed-structure tuning against an array of plant models).

Where a schedule is used, joint j's gains at its angle theta act together with every other
joint's gains at that joint's own angle. At each design angle theta_k the design therefore
tunes the position gains of *all* joints at theta_k at once, (kp, ki) per joint for a PI
and (kp, ki, kd) for a PIDF, against the N + 1 coupled models that use them:

* every joint at theta_k (the Table III situation);
* joint j at theta_k, the others upright at their upright gains (Fig 16), for each j.

The upright gains are tuned first against the upright spine. Tuning maximises the least
normalised slack of every requirement of every model (:class:`Requirements`: decay floor,
damping, loop-at-a-time phase and gain margins of every loop, the disk margin), an
epigraph problem ``max s  s.t.  r_i(gains) >= s`` solved by SLSQP in log gains, bounded
by the gain ceilings. Each ratio is capped (:data:`CAP`), so once a requirement is met
with room the others are pushed; the slowest pole's ratio keeps rising past its floor
towards a speed goal (``tune_decay_goal_per_s``), so the room left is spent on speed.
The angles are tuned outwards from upright (on a symmetric grid only the upper half:
the spine is mirror-symmetric, so -theta takes the gains of theta), each one warm-started
from its inward neighbour and pulled weakly towards it (:data:`SMOOTH`), so that the schedule varies
smoothly and its interpolation between design angles holds (the check grid of
:mod:`spinectl.gains._check` verifies that). An angle whose tuning
ends short of a requirement is tuned again without the speed goal, from its inward
neighbour's gains, from the upright gains and from the inward gains with the starting
proportional gains, with more iterations; the best is kept. Then, from the outside in, an
angle still short starts once more from its outward neighbour's gains where those pass.

The inner loops keep their single-joint design (:func:`spinectl.gains.design_inner`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from ._certificate import PointCertificate, Requirements, certify
from ._coupled import CoupledPoint

#: Ratios of a figure to its requirement are capped here: past it, a requirement gives
#: way to the others.
CAP = 3.0
#: Weight of the pull towards the inward neighbour's log gains (per squared log unit).
SMOOTH = 2e-3
#: SLSQP iterations per design angle (the first angle gets three times as many).
ITERATIONS = 40
#: Least gain the tuning may reach (every gain, in its own unit).
GAIN_FLOOR = 1e-4
#: Finite-difference step of the constraint Jacobian, in log gain.
FD_STEP = 1e-4


def decay_ratio(decay_per_s: float, floor_per_s: float, goal_per_s: float) -> float:
    """The slowest pole's decay as a ratio: decay / floor up to the floor (1 there), then
    rising linearly to :data:`CAP` at the tuning's speed goal, so that the tuning keeps
    making the slowest mode faster while the other requirements have room."""
    floor = max(floor_per_s, 1e-3)
    if decay_per_s <= floor or goal_per_s <= floor:
        return decay_per_s / floor
    return 1.0 + (CAP - 1.0) * (decay_per_s - floor) / (goal_per_s - floor)


def ratio_vector(c: PointCertificate, req: Requirements, goal_per_s: float = 0.0
                 ) -> np.ndarray:
    """Each requirement's figure over its bound, capped at :data:`CAP`: the slowest
    pole's decay (:func:`decay_ratio`, towards ``goal_per_s``), the least damping, every
    loop's phase and gain margins and the disk margin (a value >= 1 meets the
    requirement)."""
    def rat(v, lim):
        return np.asarray(v, float) / max(lim, 1e-9)
    decay = decay_ratio(-c.max_real, req.min_decay_per_s, goal_per_s)
    r = np.r_[decay, rat(c.min_damping, req.min_damping),
              rat(c.outer_pm_deg, req.phase_margin_deg), rat(c.inner_pm_deg, req.phase_margin_deg),
              rat(c.outer_gm_db, req.gain_margin_db), rat(c.inner_gm_db, req.gain_margin_db),
              rat(c.disk_margin, req.disk_margin)]
    return np.minimum(np.nan_to_num(r, nan=-1.0, posinf=CAP), CAP)


@dataclass
class JointTuning:
    """The tuned position gains of one tip load.

    Attributes
    ----------
    outer : ndarray (R, N, m)
        Gains per row (kp, ki[, kd]), joint and design angle.
    slack : ndarray (m,)
        Least normalised slack of the models of each angle at the search's disk-margin
        bound (>= 0: every requirement met).
    evaluations : int
        Certificates computed.
    """

    outer: np.ndarray
    slack: np.ndarray
    evaluations: int = 0

    def gains(self, k: int, upright: int, joint: int | None = None) -> np.ndarray:
        """(R, N) outer gains at angle index ``k`` for every joint, or for ``joint`` only
        with the others at the upright index."""
        if joint is None:
            return self.outer[:, :, k].copy()
        g = self.outer[:, :, upright].copy()
        g[:, joint] = self.outer[:, joint, k]
        return g


def _bounds(req: Requirements, rows: int, n: int) -> list[tuple[float, float]]:
    hi = np.log(np.asarray(req.max_gains[:rows], float))
    return [(np.log(GAIN_FLOOR), float(hi[r])) for r in range(rows) for _ in range(n)]


def _tune(models, deps: list, req: Requirements, goal: float, x0: np.ndarray,
          pull: np.ndarray | None, bounds, iterations: int, counter: list
          ) -> tuple[np.ndarray, float]:
    """SLSQP on ``max s - SMOOTH |x - pull|^2  s.t.  ratios(x) >= s``. ``models(x, idx)``
    gives the certificates ``idx`` of log gains x; ``deps[i]`` lists the models that
    variable i acts on, so a finite-difference column recomputes only those. Returns
    (x, least slack at x)."""
    cache = {}

    def per_model(x, idx):
        key = (x.tobytes(), idx)
        if key not in cache:
            counter[0] += 1
            cache[key] = ratio_vector(models(x, idx), req, goal)
        return cache[key]

    def ratios(x):
        return np.concatenate([per_model(x, q) for q in range(n_models)])

    n_models = 1 + max(max(d) for d in deps)
    sizes = [per_model(x0, q).size for q in range(n_models)]
    offs = np.r_[0, np.cumsum(sizes)]

    def jac(z):
        x = z[:-1]
        base = ratios(x)
        jm = np.zeros((base.size, z.size))
        jm[:, -1] = -1.0
        for i in range(x.size):
            xp = x.copy()
            xp[i] += FD_STEP
            for q in deps[i]:
                jm[offs[q]:offs[q + 1], i] = (per_model(xp, q) - base[offs[q]:offs[q + 1]]
                                              ) / FD_STEP
        return jm

    def obj(z):
        f = -z[-1]
        if pull is not None:
            f += SMOOTH * float(np.sum((z[:-1] - pull) ** 2))
        return f

    def grad(z):
        g = np.zeros_like(z)
        g[-1] = -1.0
        if pull is not None:
            g[:-1] = 2 * SMOOTH * (z[:-1] - pull)
        return g

    z0 = np.r_[x0, ratios(x0).min()]
    r = minimize(obj, z0, jac=grad, method="SLSQP",
                 constraints=[{"type": "ineq", "fun": lambda z: ratios(z[:-1]) - z[-1],
                               "jac": jac}],
                 bounds=list(bounds) + [(-10.0, CAP)],
                 options={"maxiter": iterations, "ftol": 1e-7})
    x = np.clip(r.x[:-1], [b[0] for b in bounds], [b[1] for b in bounds])
    best = ratios(x).min()
    if best < ratios(x0).min():  # SLSQP may end worse than its start on a kinked problem
        x, best = x0, ratios(x0).min()
    return x, float(best) - 1.0


def tune_load(fig16: list, table3: list[CoupledPoint], upright: int, inner: np.ndarray,
              start: np.ndarray, req: Requirements, goal_per_s: float = 0.0,
              tick=None, mirror: bool = False, mid: tuple | None = None) -> JointTuning:
    """Tune every joint's position gains at every design angle of one tip load.

    Parameters
    ----------
    fig16 : list of list of CoupledPoint
        [joint][angle]: joint j at the angle, the others upright.
    table3 : list of CoupledPoint
        [angle]: every joint at the angle.
    upright : int
        Index of the angle 0.
    inner : ndarray (2, N, m)
        Inner-loop (kp, ki) per joint and angle.
    start : ndarray (R, N)
        Gains the upright tuning starts from (R = 2: PI, 3: PIDF).
    req : Requirements
    goal_per_s : float
        Decay rate of the slowest pole the tuning aims for past the floor [1/s].
    tick : callable, optional
        Called with the number of joints finished at each angle (progress).
    mirror : bool
        The grid is symmetric about upright: the angles below it take the gains of their
        mirror angles above it (the spine, its coils and its load are mirror-symmetric,
        so the models at -theta are those at theta with the coils swapped), and only the
        upper half is tuned.
    mid : (fig16, table3), optional
        The models halfway between neighbouring design angles ([joint][interval] and
        [interval], interval k between angles k and k + 1): each angle is tuned with the
        midpoint of its interval towards upright too, at the gains the schedule
        interpolates there, so the schedule holds between its design angles.

    Returns
    -------
    JointTuning
    """
    tuner = _LoadTuner(fig16, table3, upright, inner, start, req, goal_per_s, mid)
    x = tuner.tune_upright()
    if tick:
        tick(tuner.n)
    sides = [list(range(upright + 1, len(table3)))]
    if not mirror:
        sides.append(list(range(upright - 1, -1, -1)))
    for side in sides:
        tuner.sweep(side, x, mirror, tick)
        tuner.repair(side, mirror)
    tuner.result.evaluations = tuner.counter[0]
    return tuner.result


class _LoadTuner:
    """The state of one load's tuning (see :func:`tune_load`): the models, the gains found
    so far (:attr:`result`) and the evaluation counter."""

    def __init__(self, fig16, table3, upright, inner, start, req, goal_per_s, mid):
        self.fig16, self.table3, self.upright, self.inner = fig16, table3, upright, inner
        self.start, self.req, self.goal, self.mid = start, req, goal_per_s, mid
        self.rows, self.n = start.shape
        self.bounds = _bounds(req, self.rows, self.n)
        self.lo = np.array([b[0] for b in self.bounds])
        self.hi = np.array([b[1] for b in self.bounds])
        m = len(table3)
        self.result = JointTuning(np.zeros((self.rows, self.n, m)), np.zeros(m))
        self.counter = [0]

    def _gains(self, k: int) -> np.ndarray:
        return self.result.outer[:, :, k]

    @staticmethod
    def _with_joint(base, j, g_j):
        g = base.copy()
        g[:, j] = g_j
        return g

    def tune_upright(self) -> np.ndarray:
        """Tune the upright gains against the upright spine; returns their log gains."""
        u, rows, n = self.upright, self.rows, self.n

        def models_up(x, q):
            return certify(self.table3[u], np.exp(x).reshape(rows, n), self.inner[:, :, u],
                           self.req, exact_disk=False)

        x, self.result.slack[u] = _tune(models_up, [[0]] * (rows * n), self.req, self.goal,
                                        np.clip(np.log(self.start).ravel(), self.lo, self.hi),
                                        None, self.bounds, 3 * ITERATIONS, self.counter)
        self.result.outer[:, :, u] = np.exp(x).reshape(rows, n)
        return x

    def angle_models(self, k: int, k_in: int):
        """(models(z, q), deps) of angle k whose inward neighbour is k_in: Table III and
        each joint's Fig 16 at k, and (with ``mid``) at the midpoint towards k_in."""
        rows, n, inner, req = self.rows, self.n, self.inner, self.req
        up_gains, i_up = self._gains(self.upright), inner[:, :, self.upright]
        iv = min(k, k_in)
        g_in, i_in = self._gains(k_in), inner[:, :, k_in]
        i_mid = 0.5 * (i_in + inner[:, :, k])
        wj = self._with_joint

        def models(z, q):
            g = np.exp(z).reshape(rows, n)
            if q == 0:
                return certify(self.table3[k], g, inner[:, :, k], req, exact_disk=False)
            if q <= n:
                j = q - 1
                return certify(self.fig16[j][k], wj(up_gains, j, g[:, j]),
                               wj(i_up, j, inner[:, j, k]), req, exact_disk=False)
            g_mid = 0.5 * (g_in + g)
            if q == n + 1:
                return certify(self.mid[1][iv], g_mid, i_mid, req, exact_disk=False)
            j = q - n - 2
            return certify(self.mid[0][j][iv], wj(up_gains, j, g_mid[:, j]),
                           wj(i_up, j, i_mid[:, j]), req, exact_disk=False)

        deps = [[0, 1 + j] + ([n + 1, n + 2 + j] if self.mid is not None else [])
                for _ in range(rows) for j in range(n)]
        return models, deps

    def tune_at(self, k: int, k_in: int, starts, mirror: bool,
                floor: float = -np.inf) -> None:
        """Tune angle k from ``starts`` (retried without the speed goal while short of a
        requirement); kept when its slack beats ``floor``."""
        models, deps = self.angle_models(k, k_in)
        y, sl = _tune(models, deps, self.req, self.goal, starts[0], starts[0], self.bounds,
                      ITERATIONS, self.counter)
        for s0 in starts if sl < 0 else ():
            y2, sl2 = _tune(models, deps, self.req, 0.0, s0, s0, self.bounds,
                            3 * ITERATIONS, self.counter)
            if sl2 > sl:
                y, sl = y2, sl2
            if sl >= 0:
                break
        if sl <= floor:
            return
        t = self.result
        t.outer[:, :, k] = np.exp(y).reshape(self.rows, self.n)
        t.slack[k] = sl
        if mirror:  # the spine is mirror-symmetric: -theta takes the gains of theta
            t.outer[:, :, 2 * self.upright - k] = t.outer[:, :, k]
            t.slack[2 * self.upright - k] = sl

    def sweep(self, side: list, x_up: np.ndarray, mirror: bool, tick=None) -> None:
        """Tune the angles of ``side`` outwards, each from its inward neighbour's gains,
        the upright gains and the inward gains with the starting proportional gains."""
        n = self.n
        step = 1 if side and side[0] > self.upright else -1
        for k in side:
            inward = np.log(self._gains(k - step)).ravel()
            stiff = inward.copy()
            stiff[:n] = np.clip(np.log(self.start[0]), self.lo[:n], self.hi[:n])
            self.tune_at(k, k - step, [inward, x_up, stiff], mirror)
            if tick:
                tick(2 * n if mirror else n)

    def repair(self, side: list, mirror: bool) -> None:
        """From the outside in, an angle short of a requirement starts again from its
        outward neighbour's gains where that neighbour passes."""
        step = 1 if side and side[0] > self.upright else -1
        sl = self.result.slack
        for k in reversed(side[:-1]):
            if sl[k] < 0 <= sl[k + step]:
                self.tune_at(k, k - step, [np.log(self._gains(k + step)).ravel()], mirror,
                             sl[k])
