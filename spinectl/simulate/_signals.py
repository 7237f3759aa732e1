"""What a run shares whichever controller it has: sensors, the scenario's signals, the
initial state, the divergence check, the result and its table."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import SimulationError
from ..model import Spine
from ..scenarios import Scenario
from ._controllers import RolledController


@dataclass(frozen=True)
class Sensors:
    """Sensor models.

    Parameters
    ----------
    encoder_rad : float
        Encoder resolution [rad] (0: ideal).
    current_noise_A : float
        Standard deviation of the current measurement noise [A].
    seed : int
        Seed of the noise.
    """

    encoder_rad: float = 0.0
    current_noise_A: float = 0.0
    seed: int = 0


#: Ideal sensors (the default of the run functions).
_IDEAL = Sensors()


@dataclass
class SimResult:
    """One run: time series and metadata.

    Parameters
    ----------
    data : pandas.DataFrame
        Time series, units in the column names.
    scenario, controller : str
        Names.
    dt_s : float
        Plant sample time [s].
    wall_s : float
        Wall time of the run [s].
    meta : dict
        Tip load, native flag and the scenario's labels.
    stats : pandas.DataFrame, optional
        One row per call of a Python-side controller.
    events : list
        The controller's recorded failures.
    """

    data: pd.DataFrame
    scenario: str
    controller: str
    dt_s: float
    wall_s: float
    meta: dict = field(default_factory=dict)
    stats: pd.DataFrame | None = None  # per controller call (Python-side controllers)
    events: list = field(default_factory=list)

    def __repr__(self):
        last = self.data.iloc[-1]
        n = sum(c.startswith("theta") for c in self.data.columns)
        th = ", ".join(f"{np.rad2deg(last[f'theta{j + 1}_rad']):.2f}" for j in range(n))
        return (f"SimResult({self.controller} on {self.scenario}: {len(self.data)} samples of "
                f"{self.dt_s:g} s, final angles [{th}] deg, wall {self.wall_s:.2f} s)")

    def to_timeresponse(self, outputs=None):
        """The run as python-control's ``TimeResponseData``, signals named.

        Parameters
        ----------
        outputs : list of str, optional
            Columns of :attr:`data` to give as outputs (default: the joint angles [rad],
            then the left and right coil currents [A], the measurement the controllers
            read).

        Returns
        -------
        control.TimeResponseData
            ``time`` [s]; ``states`` the plant's continuous states (joint angles [rad],
            rates [rad/s], left and right coil flux linkages [Wb]); ``inputs`` the duty
            cycles of the left and right coils; ``outputs`` as asked; labels the column
            names, so ``resp.outputs[resp.output_labels.index("theta5_rad")]`` is joint 5.

        Examples
        --------
        >>> from spinectl import Spine, controllers, load_params, scenarios
        >>> p = load_params()
        >>> r = controllers.run(Spine(p), scenarios.fig16(p.n, step_deg=1.0, duration_s=0.05),
        ...                     controllers.make("pi-torque", p))
        >>> resp = r.to_timeresponse()
        >>> resp.states.shape, resp.input_labels[:2], resp.output_labels[4]
        ((20, 500), ['duty_left1', 'duty_left2'], 'theta5_rad')
        """
        import control

        d = self.data
        n = sum(1 for c in d.columns if c.startswith("theta") and c.endswith("_rad"))
        j = range(1, n + 1)
        states = ([f"theta{k}_rad" for k in j] + [f"omega{k}_radps" for k in j]
                  + [f"flux_left{k}_Wb" for k in j] + [f"flux_right{k}_Wb" for k in j])
        inputs = [f"duty_left{k}" for k in j] + [f"duty_right{k}" for k in j]
        outputs = list(outputs) if outputs is not None else (
            [f"theta{k}_rad" for k in j] + [f"i_left{k}_A" for k in j]
            + [f"i_right{k}_A" for k in j])
        missing = [c for c in states + inputs + outputs if c not in d.columns]
        if missing:
            raise SimulationError(f"to_timeresponse: the run has no column(s) {missing}")
        return control.TimeResponseData(
            d["t_s"].to_numpy(), d[outputs].to_numpy().T, states=d[states].to_numpy().T,
            inputs=d[inputs].to_numpy().T, output_labels=outputs, state_labels=states,
            input_labels=inputs, title=f"{self.controller} on {self.scenario}",
            sysname=self.controller)


def _log_names(model: Spine, ctrl: RolledController) -> list[str]:
    n = model.n
    j = range(1, n + 1)
    return ([f"i_left{k}_A" for k in j] + [f"i_right{k}_A" for k in j] + [f"tau{k}_Nm" for k in j]
            + ["copper_W", "power_W"] + [f"tau_contact{k}_Nm" for k in j]
            + model.layout.u_names() + list(ctrl.aux_names))




def _signals(model: Spine, sc: Scenario, t: np.ndarray, command: str):
    n = model.n
    zeros = np.zeros((t.size, n))
    w = sc.torque.sample(t) if sc.torque is not None else zeros
    if command == "duty":
        cmd = sc.duty.sample(t) if sc.duty is not None else np.zeros((t.size, 2 * n))
    else:
        cmd = sc.reference.sample(t) if sc.reference is not None else zeros
    for name, arr, width in (("torque", w, n), (command, cmd, 2 * n if command == "duty" else n)):
        if arr.shape[1] != width:
            raise SimulationError(f"scenario {sc.name}: signal '{name}' has {arr.shape[1]} "
                                  f"channels, expected {width}")
    return cmd, w


def _initial(model: Spine, sc: Scenario):
    x0 = model.x0(sc.theta0)
    return x0, np.zeros(model.n)


def _check_finite(z, log, t, names):
    bad = ~np.isfinite(z)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise SimulationError(f"simulation diverged at t = {t[k]:.6g} s: state '{names[j]}' = "
                              f"{z[k, j]}")
    badl = ~np.isfinite(log)
    if badl.any():
        k, j = np.argwhere(badl)[0]
        raise SimulationError(f"simulation diverged at t = {t[k]:.6g} s: signal "
                              f"'{names[len(z[0]) + j] if len(names) > len(z[0]) + j else j}' "
                              "is not finite")


def _frame(model: Spine, ctrl: RolledController, t, z, log, cmd, sc: Scenario) -> pd.DataFrame:
    n = model.n
    lay = model.layout
    cols = {"t_s": t}
    xn = lay.x_names()
    for k in range(lay.nx):
        cols[xn[k]] = z[:, k]
    for k in range(n):
        cols[f"contact{k + 1}"] = z[:, lay.nx + k].round().astype(int)
    for name, col in zip(_log_names(model, ctrl), log.T, strict=True):
        cols[name] = col
    if ctrl.command == "reference" and sc.reference is not None:
        for k in range(n):
            cols[f"ref{k + 1}_rad"] = cmd[:, k]
    return pd.DataFrame(cols)


def _noise(n: int, steps: int, sensors: Sensors) -> np.ndarray:
    if sensors.current_noise_A <= 0:
        return np.zeros((steps, 2 * n))
    rng = np.random.default_rng(sensors.seed)
    return rng.normal(0.0, sensors.current_noise_A, (steps, 2 * n))
