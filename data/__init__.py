"""Shipped data: the default spine, sample data sets and tables (installed as spinectl.data)."""
