"""raytold_jax: RAY-TOLD (MPPI + a TD-MPC2-style LiDAR latent model) in JAX."""

__version__ = "0.1.0"
