"""Synthetic identification data generated with spinectl's own model.

These files stand in for FEA exports and bench measurements, which the project
does not have. They are labelled ``# synthetic`` in their first lines (read them
with ``pandas.read_csv(path, comment="#")``; spinectl's readers do this):

* ``data/sample_flux_fea.csv``: an FEA-like magnetostatic sweep: flux linkage of
  the left coil from eq 16 (:func:`spinectl.flux.flux_linkage`) with the paper's
  coefficients at 19 angles (-4.5 to 4.5 deg, 0.5 deg apart) x 40 currents (0.125
  to 5 A), times (1 + 0.01 e), e standard normal (1 % Gaussian noise, seed 0).
* ``data/sample_torque_fea.csv``: torque of the left coil from eq 19
  (:func:`spinectl.flux.torque`) at the same angles and currents 0.25 to 2 A in
  0.25 A steps, times (1 + 0.01 e) (seed 1).
* ``data/sample_voltage_steps.csv``: blocked-rotor voltage steps, one experiment
  per angle (-4 to 4 deg, 1 deg apart): 0 V for 5 ms, a 12.5 V step for 150 ms,
  then 0 V for 200 ms, logged at 2 kHz. The coil follows the model's own eq 17
  (:class:`spinectl.model.Spine`, its ``ode`` with the rotor held) with R = 2.5 ohm
  (the default spine), integrated by CVODES; logged voltage + N(0, 0.02 V), logged
  current + N(0, 5 mA) (so it dips slightly below 0 with the coil off), seed 2.

Regenerate them with ``python -m identification.synthetic --out-dir data --force``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl import io
from spinectl.errors import SpinectlError, as_flags
from spinectl.model import Spine
from spinectl.params import SpineParams, load_params

FLUX_FILE = "sample_flux_fea.csv"
TORQUE_FILE = "sample_torque_fea.csv"
STEPS_FILE = "sample_voltage_steps.csv"

SWEEP_ANGLES_DEG = np.round(np.arange(-4.5, 4.5001, 0.5), 6)
SWEEP_CURRENTS_A = np.round(np.arange(1, 41) * 0.125, 6)
TORQUE_CURRENTS_A = np.round(np.arange(1, 9) * 0.25, 6)
STEP_ANGLES_DEG = np.arange(-4.0, 4.0001, 1.0)


def paper_coeffs() -> fx.FluxCoeffs:
    """The paper's eq 16 coefficients, as the default spine holds them."""
    return load_params().flux


def flux_sweep(coeffs: fx.FluxCoeffs | None = None, angles_deg=SWEEP_ANGLES_DEG,
               currents_A=SWEEP_CURRENTS_A, noise: float = 0.01, seed: int = 0) -> pd.DataFrame:
    """FEA-like flux sweep: eq 16 on an angle x current grid, times (1 + noise e).

    e is standard normal; the domain check of eq 16 is off.

    Parameters
    ----------
    coeffs : FluxCoeffs, optional
        Flux coefficients of the left coil; the paper's (:func:`paper_coeffs`) by default.
    angles_deg : array_like
        Joint angles [deg] (degrees at this edge: the sample file's column is theta_deg).
    currents_A : array_like
        Coil currents [A].
    noise : float
        Relative standard deviation of the multiplicative noise (0.01 = 1 %).
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``).

    Returns
    -------
    pandas.DataFrame
        Columns ``theta_deg``, ``current_A``, ``flux_Wb``, one row per grid point.
    """
    c = coeffs or paper_coeffs()
    th, cur = (a.ravel() for a in np.meshgrid(np.asarray(angles_deg, float),
                                              np.asarray(currents_A, float), indexing="ij"))
    lam = fx.flux_linkage(np.deg2rad(th), cur, c, check="off")
    rng = np.random.default_rng(seed)
    lam = lam * (1 + noise * rng.standard_normal(lam.size))
    return pd.DataFrame({"theta_deg": th, "current_A": cur, "flux_Wb": lam})


def torque_sweep(coeffs: fx.FluxCoeffs | None = None, angles_deg=SWEEP_ANGLES_DEG,
                 currents_A=TORQUE_CURRENTS_A, noise: float = 0.01, seed: int = 1,
                 ) -> pd.DataFrame:
    """FEA-like torque sweep: eq 19 on an angle x current grid, times (1 + noise e).

    e is standard normal; the domain check of eq 16 is off.

    Parameters
    ----------
    coeffs : FluxCoeffs, optional
        Flux coefficients of the left coil; the paper's (:func:`paper_coeffs`) by default.
    angles_deg : array_like
        Joint angles [deg] (converted to rad for the output).
    currents_A : array_like
        Coil currents [A].
    noise : float
        Relative standard deviation of the multiplicative noise (0.01 = 1 %).
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``).

    Returns
    -------
    pandas.DataFrame
        Columns ``theta_rad``, ``current_A``, ``torque_Nm``, one row per grid point.
    """
    c = coeffs or paper_coeffs()
    th, cur = (a.ravel() for a in np.meshgrid(np.deg2rad(np.asarray(angles_deg, float)),
                                              np.asarray(currents_A, float), indexing="ij"))
    tau = fx.torque(th, cur, c, check="off")
    rng = np.random.default_rng(seed)
    tau = tau * (1 + noise * rng.standard_normal(tau.size))
    return pd.DataFrame({"theta_rad": th, "current_A": cur, "torque_Nm": tau})


def _blocked_rotor(model: Spine, params: SpineParams):
    """CVODES integrator of joint 1's left-coil flux with the rotor held: the model's
    own eq 17 (the flux row of ``Spine.ode``), parameters (theta, duty)."""
    n = model.n
    lam = ca.SX.sym("flux")
    th = ca.SX.sym("theta")
    duty = ca.SX.sym("duty")
    z = ca.SX.zeros(n - 1)
    x = ca.vertcat(th, z, ca.SX.zeros(n), lam, z, ca.SX.zeros(n))
    u = ca.vertcat(duty, ca.SX.zeros(2 * n - 1))
    pv = model.pvec(params)
    xdot = model.ode(x, u, ca.SX.zeros(n), pv)[2 * n]
    current = model.outputs(x, u, pv)[0][0]
    dae = {"x": lam, "p": ca.vertcat(th, duty), "ode": xdot}
    f_i = ca.Function("i_left1", [lam, th], [current])
    return dae, f_i


def voltage_steps(params: SpineParams | None = None, angles_deg=STEP_ANGLES_DEG,
                  step_V: float = 12.5, pre_s: float = 0.005, on_s: float = 0.15,
                  off_s: float = 0.2, dt_s: float = 5e-4, voltage_noise_V: float = 0.02,
                  current_noise_A: float = 0.005, seed: int = 2) -> pd.DataFrame:
    """Blocked-rotor voltage-step experiments simulated with :class:`spinectl.model.Spine`.

    One experiment per angle: 0 V for ``pre_s``, ``step_V`` for ``on_s``, 0 V for
    ``off_s``, sampled every ``dt_s`` (the drive holds each sample's voltage until
    the next). The coil resistance and flux coefficients are ``params``' (default:
    the shipped spine). The flux follows eq 17 (the flux row of ``Spine.ode``).

    Parameters
    ----------
    params : SpineParams, optional
        Spine parameters (coil resistance, bus voltage, flux coefficients); the shipped
        spine by default.
    angles_deg : array_like
        Held joint angles [deg], one experiment each.
    step_V : float
        Step voltage [V], 0 < step_V <= the bus voltage.
    pre_s, on_s, off_s : float
        Durations [s] before, of and after the step.
    dt_s : float
        Sample time [s].
    voltage_noise_V : float
        Standard deviation of the noise added to the logged voltage [V].
    current_noise_A : float
        Standard deviation of the noise added to the logged current [A].
    seed : int
        Seed of the noise generator.

    Returns
    -------
    pandas.DataFrame
        Columns ``experiment``, ``t_s``, ``theta_deg``, ``voltage_V``, ``current_A``.

    Raises
    ------
    SpinectlError
        When ``step_V`` is not in (0, bus voltage].
    """
    p = params or load_params()
    model = Spine(p)
    dae, f_i = _blocked_rotor(model, p)
    vbus = p.electrical.bus_voltage_V
    if not 0 < step_V <= vbus:
        raise SpinectlError(f"step_V: expected 0 < step <= the bus voltage {vbus} V, "
                            f"got {step_V}")
    k_pre, k_on, k_off = (int(round(s / dt_s)) for s in (pre_s, on_s, off_s))
    n_s = k_pre + k_on + k_off + 1
    t = np.arange(n_s) * dt_s
    v_cmd = np.zeros(n_s)
    v_cmd[k_pre:k_pre + k_on] = step_V  # held from each sample to the next
    opts = {"abstol": 1e-12, "reltol": 1e-10}
    rng = np.random.default_rng(seed)
    frames = []
    for k, ang in enumerate(np.asarray(angles_deg, dtype=float)):
        th = np.deg2rad(ang)
        lam = np.zeros(n_s)
        # integrate phase by phase (the voltage is constant within a phase)
        for a, b in ((0, k_pre), (k_pre, k_pre + k_on), (k_pre + k_on, n_s - 1)):
            if b <= a:
                continue
            integ = ca.integrator("coil", "cvodes", dae, 0.0, list(t[a + 1:b + 1] - t[a]), opts)
            out = integ(x0=lam[a], p=[th, v_cmd[a] / vbus])
            lam[a + 1:b + 1] = np.asarray(out["xf"]).ravel()
        cur = np.asarray(f_i.map(n_s)(lam[None, :], th)).ravel()
        v_log = v_cmd + voltage_noise_V * rng.standard_normal(n_s)
        i_log = cur + current_noise_A * rng.standard_normal(n_s)
        frames.append(pd.DataFrame({"experiment": f"step{k + 1:02d}", "t_s": t,
                                    "theta_deg": ang, "voltage_V": v_log, "current_A": i_log}))
    return pd.concat(frames, ignore_index=True)


def _header(lines: list[str]) -> str:
    return "".join(f"# {ln}\n" for ln in lines)


def write_csv(path: str | Path, df: pd.DataFrame, comment: list[str], force: bool = False,
              float_format: str = "%.8g") -> Path:
    """Write ``df`` atomically with ``# ...`` comment lines first.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file.
    df : pandas.DataFrame
        The table (written without its index).
    comment : list of str
        Header lines, each written as ``# line``.
    force : bool
        Overwrite an existing file.
    float_format : str
        printf-style format of the floats.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    OutputExistsError
        When the file exists and ``force`` is False.
    """
    def write(tmp: Path):
        with open(tmp, "w") as fh:
            fh.write(_header(comment))
            df.to_csv(fh, index=False, float_format=float_format)
    return io.atomic_write(path, write, force)


def write_samples(out_dir: str | Path, force: bool = False) -> list[Path]:
    """Write the three sample files into ``out_dir`` (all checked before any is written).

    Parameters
    ----------
    out_dir : str or pathlib.Path
        The folder of the files.
    force : bool
        Overwrite existing files.

    Returns
    -------
    list of pathlib.Path
        The flux sweep, torque sweep and voltage-step files.
    """
    out = Path(out_dir)
    paths = [out / FLUX_FILE, out / TORQUE_FILE, out / STEPS_FILE]
    for q in paths:
        io.check_writable(q, force)
    p = load_params()
    c = p.flux
    coef = f"alpha = {list(c.alpha)} Wb, beta = {list(c.beta)} A (left coil, highest power first)"
    how = "python -m identification.synthetic --out-dir data --force"
    common = ["Read with pandas.read_csv(path, comment='#').", f"Regenerate: {how}"]
    flux_note = [
        "synthetic: NOT FEA or measured data. FEA-like magnetostatic sweep of the left coil's",
        "flux linkage from spinectl's eq 16 with the paper's coefficients",
        coef + ",", "19 angles x 40 currents, flux times (1 + 0.01 e), e ~ N(0, 1) (1 % noise),"
        " seed 0.", *common]
    torque_note = [
        "synthetic: NOT FEA or measured data. FEA-like torque sweep of the left coil from",
        "spinectl's eq 19 with the paper's coefficients " + coef + ",",
        "19 angles x 8 currents (0.25-2 A), torque times (1 + 0.01 e) (1 % noise), seed 1.",
        *common]
    steps_note = [
        "synthetic: NOT measured data. Blocked-rotor voltage steps simulated with spinectl's",
        "model (Spine.ode, eq 17, rotor held) with the paper's flux coefficients and",
        f"R = {p.electrical.coil_resistance_ohm} ohm: 0 V 5 ms, 12.5 V 150 ms, 0 V 200 ms, "
        "logged at 2 kHz;",
        "logged voltage + N(0, 0.02 V), logged current + N(0, 5 mA), seed 2.",
        "voltage_V holds from its sample to the next (zero-order hold).", *common]
    write_csv(paths[0], flux_sweep(), flux_note, force)
    write_csv(paths[1], torque_sweep(), torque_note, force)
    write_csv(paths[2], voltage_steps(p), steps_note, force, float_format="%.7g")
    return paths


def main(argv=None) -> int:
    """Command line ``python -m identification.synthetic``: write the sample data files.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (``--out-dir``, ``--force``); ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        Exit status: 0, or 2 after a one-line error on stderr.
    """
    ap = argparse.ArgumentParser(
        prog="python -m identification.synthetic",
        description="Write the synthetic sample data (flux sweep, torque sweep, voltage "
        "steps) from spinectl's model with the paper's coefficients and stated noise.",
        epilog="example:\n  python -m identification.synthetic --out-dir data --force",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", type=Path, default=Path("data"), help="folder (default: data)")
    ap.add_argument("--force", action="store_true", help="overwrite existing files")
    a = ap.parse_args(argv)
    try:
        for q in write_samples(a.out_dir, a.force):
            print(f"wrote {q}")
    except SpinectlError as e:
        print(f"identification.synthetic: error: {as_flags(str(e))}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
