"""The SUMO gateway: :mod:`citysim_twin.sumo.session` is the only module that imports libsumo/traci."""
