"""Build the synthetic reference dataset ``data/rat_gm/`` (see ``data/README.md``).

Ettema & Meijer's raw force traces are not public, so this dataset is simulated, and says so:
five virtual rat medial gastrocnemius muscles drawn from the paper's Table 3 (means and SDs),
contracted under the paper's protocols by the modified Hill (MH) model with the Table 1
constants, plus Gaussian force noise. Everything comes from one seeded random generator and is
written with fixed formatting, so ``python data/make_rat_gm.py`` rebuilds the folder byte for
byte.

Usage: ``python data/make_rat_gm.py [OUT_DIR]`` (default: ``rat_gm/`` beside this script,
replaced if it exists).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

import muscle_jax as mj
from muscle_jax.elements import Muscle, optimum_mtc_length
from muscle_jax.protocols import SAMPLE_DT, STIM_ON

#: Seed of the one random generator that draws the muscles, then the noise.
SEED = 2000
#: The virtual muscles, in the order they are drawn.
SUBJECTS = ("m1", "m2", "m3", "m4", "m5")
#: The model and parameter set that generate the force.
MODEL = "mh"
PARAMETER_SET = "mh_table1"
#: SD of the Gaussian noise added to every force sample (N).
NOISE_SD = 0.02
#: Element-constant rules of ``rat_gm.json`` applied to each drawn muscle: SEE strain at F_o
#: (fraction of l_osee) and PEE force at the optimum MTC length (fraction of F_o).
SEE_STRAIN = 0.05
PEE_FRACTION = 0.02
#: Velocities of the isokinetic ramps (mm/s; shortening negative), as in the paper's Fig. 3.
RAMP_VELOCITIES = (-60.0, -45.0, -27.0, -15.0, -8.0, 4.0, 8.0)
#: Where the generator is, as recorded in the manifest.
SCRIPT = "data/make_rat_gm.py"
#: The default output folder.
DEFAULT_OUT = Path(__file__).resolve().parent / "rat_gm"

PROVENANCE = (
    "SYNTHETIC DATA, NOT MEASUREMENTS. Ettema & Meijer's raw force traces of the rat medial "
    "gastrocnemius are not public; this dataset stands in for them. Five virtual muscles were "
    "drawn from the means and SDs of the paper's Table 3 (F_o, l_oce, l_osee; n = 5, 30 degC), "
    "contracted under the paper's protocols (isometric, isokinetic ramps of Fig. 3, Figs. 4 and "
    "5) by the modified Hill (MH) model of muscle_jax with the Table 1 constants, and Gaussian "
    f"noise of SD {NOISE_SD} N was added to the force. Made by {SCRIPT}; the 'generator' object "
    "records how. A model fitted to these data can at best recover the MH model that made them."
)


@dataclass(frozen=True)
class TrialSpec:
    """One trial of every muscle.

    Attributes:
      name: the trial id after the subject id (``m1_<name>``).
      role: the trial's role in the manifest.
      ramp: the isokinetic ramp, or ``None`` for an isometric contraction.
      stim_off: end of stimulation of an isometric contraction (s).
      t_end: end of the recording of an isometric contraction (s).
    """

    name: str
    role: str
    ramp: mj.Ramp | None = None
    stim_off: float = 0.25
    t_end: float = 0.35


def _v(velocity: float) -> str:
    return f"{velocity:g}"


#: The trials of each muscle, in manifest order.
TRIALS: tuple[TrialSpec, ...] = (
    TrialSpec("isometric", "isometric"),
    TrialSpec("isometric_long", "isometric_long", stim_off=1.15, t_end=1.25),
    *(TrialSpec(f"ramp_{_v(v)}", "isokinetic", mj.Ramp(v)) for v in RAMP_VELOCITIES),
    TrialSpec("fig4_fast", "fig4", mj.Ramp.of(-40.0, amplitude=4.0)),
    TrialSpec("fig4_slow", "fig4", mj.Ramp.of(-20.0, amplitude=4.0)),
    TrialSpec("fig5a_-35", "fig5a", mj.Ramp(-35.0, after=1.0)),
    TrialSpec("fig5b_-35", "fig5b", mj.Ramp(-35.0, after=0.6)),
    TrialSpec("fig5b_8", "fig5b", mj.Ramp(8.0, after=0.6)),
)


def _sig(x: float, digits: int = 4) -> float:
    """``x`` rounded to ``digits`` significant digits."""
    return float(f"{x:.{digits}g}")


def table3() -> dict[str, tuple[float, float]]:
    """Mean and SD of F_o (N), l_oce (mm) and l_osee (mm): Table 3, from ``rat_gm.json``."""
    doc = json.loads((resources.files("muscle_jax") / "parameter_sets" / "rat_gm.json").read_text())
    return {k: (float(doc["values"][k]), float(sd)) for k, sd in doc["table3_sd"].items()}


def draw_subjects(rng: np.random.Generator, base: Muscle) -> dict[str, dict[str, float]]:
    """Element overrides of each virtual muscle.

    Per muscle, in :data:`SUBJECTS` order, F_o (N), l_oce (mm) and l_osee (mm) are drawn in that
    order from normal distributions with Table 3's means and SDs and rounded to 4 significant
    digits; then ``see_s = F_o / (0.05 l_osee)**see_u`` (N/mm^u: 5 % SEE strain at F_o) and
    ``pee_p = 0.02 F_o exp(-pee_r l_m_opt)`` (N: PEE carries 2 % F_o at the optimum MTC length
    ``l_m_opt = l_oce + 0.05 l_osee + l_osee``), also rounded to 4 significant digits.
    """
    stats = table3()
    subjects = {}
    for sid in SUBJECTS:
        drawn = {k: _sig(float(rng.normal(mean, sd))) for k, (mean, sd) in stats.items()}
        F_o, l_oce, l_osee = drawn["F_o"], drawn["l_oce"], drawn["l_osee"]
        l_m_opt = l_oce + SEE_STRAIN * l_osee + l_osee
        subjects[sid] = {
            **drawn,
            "see_s": _sig(F_o / (SEE_STRAIN * l_osee) ** base.see_u),
            "pee_p": _sig(PEE_FRACTION * F_o * math.exp(-base.pee_r * l_m_opt)),
        }
    return subjects


def _r(x: float) -> float:
    """A protocol value for the manifest: 10 significant digits, as the CSVs hold lengths."""
    return _sig(float(x), 10)


def protocol_of(spec: TrialSpec, muscle: Muscle) -> tuple[mj.Protocol, dict]:
    """The protocol of ``spec`` for ``muscle``, centred on its optimum MTC length, and its
    description for the manifest (s, mm, mm/s)."""
    l_opt = float(optimum_mtc_length(muscle))
    if spec.ramp is None:
        protocol = mj.isometric(l_opt, stim_off=spec.stim_off, t_end=spec.t_end)
        info = {
            "kind": "isometric",
            "l_m_mm": _r(l_opt),
            "stim_on_s": _r(STIM_ON),
            "stim_off_s": _r(spec.stim_off),
        }
        return protocol, info
    ramp = spec.ramp
    protocol = mj.isokinetic(ramp, l_m_mid=l_opt)
    info = {
        "kind": "isokinetic",
        "velocity_mm_s": _r(ramp.velocity),
        "duration_s": _r(ramp.duration),
        "amplitude_mm": _r(ramp.amplitude),
        "start_s": _r(ramp.start),
        "after_s": _r(ramp.after),
        "stim_on_s": _r(ramp.stim_on),
        "stim_off_s": _r(ramp.stim_off),
        "l_m_start_mm": _r(protocol.l_m[0]),
    }
    return protocol, info


def make_dataset() -> mj.Dataset:
    """The reference dataset in memory: draw the muscles, then per muscle and trial (manifest
    order) simulate the MH model at ``DEFAULT_DT`` and add noise drawn from the same generator."""
    rng = np.random.default_rng(SEED)
    params = mj.load_params(PARAMETER_SET, model=MODEL)
    subjects = draw_subjects(rng, params.muscle)
    trials = []
    for sid, overrides in subjects.items():
        subject_params = params._replace(muscle=params.muscle._replace(**overrides))
        for spec in TRIALS:
            protocol, info = protocol_of(spec, subject_params.muscle)
            trace = mj.simulate(MODEL, subject_params, protocol, dt=mj.DEFAULT_DT)
            force = np.asarray(trace.F) + rng.normal(0.0, NOISE_SD, len(protocol.time))
            info["role"] = spec.role
            trials.append(mj.Trial(f"{sid}_{spec.name}", sid, protocol, force, info))
    stats = table3()
    units = {"F_o": "N", "l_oce": "mm", "l_osee": "mm"}
    generator = {
        "script": SCRIPT,
        "model": MODEL,
        "parameter_set": PARAMETER_SET,
        "history_constants": {k: float(v) for k, v in params.history._asdict().items()},
        "element_constants": {k: float(v) for k, v in params.muscle._asdict().items()},
        "dt_s": mj.DEFAULT_DT,
        "sample_rate_Hz": 1.0 / SAMPLE_DT,
        "seed": SEED,
        "noise_sd_N": NOISE_SD,
        "subject_distributions": {
            k: {"mean": mean, "sd": sd, "unit": units[k]} for k, (mean, sd) in stats.items()
        },
        "method": (
            "numpy.random.default_rng(seed) draws, per subject m1..m5, F_o, l_oce, l_osee from "
            "normal distributions (rounded to 4 significant digits); see_s = F_o / "
            f"({SEE_STRAIN} l_osee)^see_u and pee_p = {PEE_FRACTION} F_o exp(-pee_r (l_oce + "
            f"{1 + SEE_STRAIN} l_osee)) (4 significant digits). Each trial is muscle_jax.simulate"
            " of the model with element_constants updated by the subject's overrides and "
            "history_constants, at dt_s, centred on the subject's optimum MTC length; then, in "
            "manifest order, noise_sd_N Gaussian noise is drawn from the same generator, one "
            "value per sample, and added to the force."
        ),
    }
    return mj.Dataset(
        muscle="rat medial gastrocnemius",
        temperature_C=30.0,
        provenance=PROVENANCE,
        synthetic=True,
        subjects=subjects,
        trials=tuple(trials),
        generator=generator,
    )


def build(out_dir: str | Path = DEFAULT_OUT, *, overwrite: bool = True) -> Path:
    """Build the dataset into ``out_dir`` (replacing it if ``overwrite``); returns the folder."""
    return mj.write_dataset(make_dataset(), out_dir, overwrite=overwrite)


def main(argv: list[str]) -> None:
    """Rebuild the dataset and report its size (MB) and the time taken (s)."""
    out = Path(argv[0]) if argv else DEFAULT_OUT
    start = time.perf_counter()
    folder = build(out)
    elapsed = time.perf_counter() - start
    files = sorted(folder.iterdir())
    size = sum(f.stat().st_size for f in files)
    print(f"{folder}: {len(files)} files, {size / 1e6:.2f} MB, built in {elapsed:.1f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
