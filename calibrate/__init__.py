"""Gradient-based calibration of grid parameters against SRT / MAT / ASM targets, on the
linear static path (jaxdem.statics, implicit gradients): `transforms` (bounded parameters),
`core` (targets, loss, optimisers, identifiability), `run` (config and outputs), `cli`
(`jaxdem calibrate`)."""
