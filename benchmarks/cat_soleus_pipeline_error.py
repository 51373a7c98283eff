"""The force error of a calibrated cat soleus pipeline's own simulations: for each stage of a
pipeline file, the largest ``|F(scheme, dt) - F(reference)|`` (N) over every sample of the
stage's trials, at the constants ``muscle-jax calibrate`` wrote for it, with the pipeline's scheme
and step against SDIRK2 at 0.1 ms (the reference of ``cat_soleus_fit.py``).

Run from the repository root after the README's import and a calibration per pipeline::

    muscle-jax calibrate data/pipelines/cat_soleus.json --data out/hl-3mm-s --out out/cal-a
    python benchmarks/cat_soleus_pipeline_error.py data/pipelines/cat_soleus.json out/cal-a

It prints one line per stage. An H stage is simulated with H at the calibrated element constants,
a target stage with the target model (the pipeline's ``model``) at all calibrated constants.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import muscle_jax as mj
from fitting.loss import make_batches, predict
from fitting.pipeline import base_model, load_pipeline, stage_dataset
from muscle_jax.datasets import load_dataset

#: The reference simulation: scheme, dt (s).
REFERENCE = ("sdirk2", 1e-4)


def forces(model, params, batches, scheme: str, dt: float) -> np.ndarray:
    """Simulated force of every real sample of every batch (N), in one vector."""
    out = []
    for b in batches:
        F = np.asarray(predict(model, params, b, {}, dt=dt, scheme=scheme))
        out.append(F[np.asarray(b.mask) > 0])
    return np.concatenate(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pipeline", help="the pipeline file")
    parser.add_argument("calibrated", help="the folder muscle-jax calibrate wrote (params.json)")
    parser.add_argument("--data", default="out/hl-3mm-s", help="the dataset it was calibrated on")
    args = parser.parse_args(argv)
    mj.use_cpu_cores()
    pipeline = load_pipeline(args.pipeline)
    data = load_dataset(args.data)
    target = base_model(pipeline.model)
    for stage in pipeline.stages:
        free = stage.free_for(pipeline.model)
        if free is None:
            continue
        model = stage.model_for(pipeline.model)
        params = mj.load_params(f"{args.calibrated}/params.json", model=model)
        batches = make_batches(stage_dataset(data, stage, free), params)
        reference = forces(model, params, batches, *REFERENCE)
        own = forces(model, params, batches, pipeline.scheme, pipeline.dt_s)
        print(
            f"{args.pipeline}: stage {stage.name!r} ({model if model == 'h' else target}, "
            f"{pipeline.scheme} at {pipeline.dt_s:g} s): largest |F - F_ref| "
            f"{np.max(np.abs(own - reference)):.4g} N over {reference.size} samples"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
