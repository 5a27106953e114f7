"""Analysis: quadrats and densities, statistics, structural complexity, MaxEnt SDM."""
