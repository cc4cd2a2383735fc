"""Gradient-based calibration of grid parameters against SRT / MAT / ASM targets, on the
linear static path (jaxdem.statics, implicit gradients), the geometrically non-linear static
path or the differentiable dynamic tests (grid_tests.dynamic): `transforms` (bounded parameters),
`core` (targets, loss, prior, optimisers, identifiability, closing steps), `run` (config and
outputs), `cli` (`jaxdem calibrate`)."""
