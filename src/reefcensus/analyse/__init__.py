"""Analysis: structural complexity (this module), with quadrats and densities, statistics
and the species distribution model to come."""
