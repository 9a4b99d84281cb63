"""Readers and writers of raw formats (CitySim CSV/Parquet, lane polygons, signal logs, OSM).

Raw formats in, canonical objects out. Nothing in this package imports SUMO.
"""
