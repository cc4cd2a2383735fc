import jax

# float64 for validation; float32 systems are made explicitly with dtype=jnp.float32
jax.config.update("jax_enable_x64", True)
