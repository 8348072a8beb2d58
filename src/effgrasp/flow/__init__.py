"""Probability path, ODE solvers, energy-field guidance, diffusion baseline."""
