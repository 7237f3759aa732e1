"""Identification of the flux-linkage model and torque lookup tables from data.

Fit alpha(theta), beta(theta) of eq 16 to FEA or measured flux-linkage points
(:func:`fit_flux`), or to blocked-rotor voltage steps (:func:`fit_steps`, which
also estimates the coil resistance), and build the torque lookup table of eq 20
from torque data or a flux model (:func:`table_from_torque`,
:func:`table_from_coeffs`). The model is spinectl's own (:mod:`spinectl.flux`);
the coefficient files written here are read by :func:`spinectl.params.load_coeffs`.
Command line: ``spinectl fit``, ``spinectl fit-steps``, ``spinectl table``.
"""

from .coeffile import coefficient_text, write_coefficients
from .data import FluxData, read_flux_csv, read_steps_csv, read_torque_csv
from .fit import FitResult, fit_flux
from .steps import StepsResult, fit_steps, flux_points
from .table import TableResult, table_from_coeffs, table_from_torque

__all__ = [
    "FitResult", "FluxData", "StepsResult", "TableResult", "coefficient_text", "fit_flux",
    "fit_steps", "flux_points", "read_flux_csv", "read_steps_csv", "read_torque_csv",
    "table_from_coeffs", "table_from_torque", "write_coefficients",
]
