"""Synthetic CitySim-format recordings generated in SUMO, with their ground truth.

``config`` (the scenario's ``[synthesize]`` section), ``demand`` (routes and vehicle mix),
``synthesize`` (run SUMO and write the CitySim files). Everything it writes is labelled SYNTHETIC.
"""
