"""Everything that runs SUMO in-process through libsumo (the only package that imports it)."""
