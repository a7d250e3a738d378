from raytold_jax.evaluate.cli import main

main()
