"""Training of the TOLD model (SPEC §4): buffer, parallel envs, jitted train step, checkpoints.

Run it as ``python -m raytold_jax.train --preset cpu --run-dir runs/cpu`` (``make train``).
"""
