"""Gradient-based calibration (optax) of grid and contact parameters. Arrives with the grid
tests (issue 3); the differentiable rollout it builds on is `jaxdem.simulate.rollout`."""
