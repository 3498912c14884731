"""KineDepth-Viz."""
