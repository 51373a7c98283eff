"""Fitting layer: estimate muscle_jax model constants from measured force traces by
backpropagating through whole contractions.

Floors: :mod:`fitting.transforms` (unconstrained variables), :mod:`fitting.loss` (batched,
masked loss over trials), :mod:`fitting.optimize` (optax L-BFGS / Adam, or optimistix's
Levenberg-Marquardt from :mod:`fitting.least_squares`; several starts),
:mod:`fitting.uncertainty` (Gauss-Newton standard errors), :mod:`fitting.recipes` (the paper's
staged procedure), :mod:`fitting.pipeline` (a staged calibration described in a file),
:mod:`fitting.design` (experiment design by Fisher information: ``from fitting import design``;
its candidate space in :mod:`fitting.design_space`, its simulation and check in
:mod:`fitting.design_check`).
"""

from fitting.loss import TrialBatch, make_batches, residuals, weighted_loss
from fitting.optimize import FitResult, fit
from fitting.pipeline import CalibrationResult, Pipeline, calibrate, load_pipeline
from fitting.recipes import paper_recipe
from fitting.transforms import Transform, make_transform
from fitting.uncertainty import Uncertainty, gauss_newton

__all__ = [
    "CalibrationResult",
    "FitResult",
    "Pipeline",
    "Transform",
    "TrialBatch",
    "Uncertainty",
    "calibrate",
    "fit",
    "gauss_newton",
    "load_pipeline",
    "make_batches",
    "make_transform",
    "paper_recipe",
    "residuals",
    "weighted_loss",
]
