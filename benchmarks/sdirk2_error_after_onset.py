"""Where SDIRK2's force error lies on the paper's ramps: the largest ``|F - F_ref|`` (% ``F_o``)
over the samples at least 0, 2, 5, 10 and 20 ms after each contraction's stimulation onset, per
model and step, ``F_ref`` being SDIRK2 at 1/64 ms (the same scheme, as in work_precision.py).

An error confined to the layer after onset would fall to the level of the rest within a few
milliseconds, and refining the steps there alone would reach the documented accuracy with few
extra steps; an error that persists says the whole step must be finer or the scheme better.

    python benchmarks/sdirk2_error_after_onset.py [--models ed,mh] [--steps 0.001,0.0005]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np
import work_precision as wp

import muscle_jax as mj

#: Times after onset (s) from which the largest error is taken.
AFTER_S = (0.0, 0.002, 0.005, 0.01, 0.02)
REFERENCE_DT = 1e-3 / 64


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="ed,mh")
    parser.add_argument("--steps", default="0.001,0.0005")
    args = parser.parse_args()
    case = wp.paper_case()
    batch = case.batch()
    t = np.asarray(batch.time)
    onset = np.argmax(np.asarray(batch.stimulation) > 0, axis=-1)
    since = t - np.take_along_axis(t, onset[:, None], axis=1)
    own = np.arange(t.shape[1])[None, :] < np.asarray(case.samples)[:, None]
    out = {"machine": platform.machine(), "reference_dt_s": REFERENCE_DT, "models": {}}
    for model in args.models.split(","):
        F_o = float(mj.load_params(None, model=model).muscle.F_o)
        reference = wp.forces(case, model, REFERENCE_DT, "sdirk2")
        rows = {}
        for dt in (float(x) for x in args.steps.split(",")):
            error = np.abs(wp.forces(case, model, dt, "sdirk2") - reference) / F_o * 100
            rows[f"{dt:g}"] = {
                f"{after * 1e3:g} ms": float(error[(since >= after) & own].max())
                for after in AFTER_S
            }
        out["models"][model] = rows
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
