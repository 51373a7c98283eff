"""``python -m muscle_jax.cli``: the ``muscle-jax`` command."""

import sys

from muscle_jax.cli import main

sys.exit(main())
