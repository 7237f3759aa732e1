"""Identification of the flux-linkage model and torque lookup tables from data."""
