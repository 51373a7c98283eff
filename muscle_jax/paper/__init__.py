"""The reproduction of Ettema & Meijer's paper, what ``muscle-jax reproduce`` writes:
:mod:`muscle_jax.paper.runs` (the simulations of the paper's ramps and of a dataset's trials),
:mod:`muscle_jax.paper.tables` (the Sect. 4.1 error tables), :mod:`muscle_jax.paper.findings`
(the seven findings and their criteria), :mod:`muscle_jax.paper.figures` (Figs 2-5B) and
:mod:`muscle_jax.paper.build` (the report: :func:`~muscle_jax.paper.build.build_report`)."""
