"""Simulation: scenes, ground-truth rendering, a simulated monocular depth model, trajectories."""
