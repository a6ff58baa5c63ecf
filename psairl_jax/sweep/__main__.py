"""`python -m psairl_jax.sweep`: see `psairl_jax.sweep` for the flags and outputs."""

import sys

from psairl_jax.sweep.command import main

if __name__ == "__main__":
    sys.exit(main())
