"""psairl_jax: parameter-sharing adversarial inverse reinforcement learning for swarms, in JAX."""

__version__ = "0.1.0"
