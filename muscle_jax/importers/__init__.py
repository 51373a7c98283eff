"""Readers of lab file formats, one module per format: :mod:`muscle_jax.importers.ddf` reads the
``.ddf`` files of Aurora Scientific's Dynamic Muscle Control software."""
