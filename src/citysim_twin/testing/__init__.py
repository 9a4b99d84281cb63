"""Reusable SYNTHETIC fixtures for tests and benchmarks (not used by the commands).

``citysim_factory`` (small valid CitySim trajectory folders), ``cosim_testnet`` (a georeferenced
signalised cross intersection), ``replay_fixtures`` (a netgenerate grid with SUMO ground truth).
"""
