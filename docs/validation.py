"""Validation on recorded cat soleus: fit on the 3 mm/s stretches, predict the 9 mm/s ones.

Rebuilds ``docs/validation.md`` and its figures (``docs/images/validation-*.png``) from Herzog &
Leonard's recordings in ``../shared/data/external/herzog_leonard_2002/``::

    python docs/validation.py            # about 10 minutes on 2 CPU cores
    python docs/validation.py --reuse    # tabulate the fits already in out/validation again

Every stage is a ``muscle-jax`` command (the same commands as docs/tutorial.md), run through
``muscle_jax.cli.main``; their outputs go to ``out/validation/``. The script then simulates
every trial of both files with each model's fitted constants and tabulates:

- per-trial RMSE (N) of each model on the 3 mm/s trials it was fitted to and on the 9 mm/s
  trials it predicts without refitting;
- residual force enhancement (RFE): the mean force over the last second of stimulation of each
  stretch trial minus that of the isometric trial at +9 mm, measured and predicted, for the
  stretch amplitudes 3, 6 and 9 mm at both speeds;
- how much halving the time step moves the predicted forces.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import muscle_jax as mj
from fitting.loss import make_batches, predict
from muscle_jax import cli
from muscle_jax.files import write_text_atomic
from muscle_jax.plotting import save_figure

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002"
MAPPINGS = ROOT / "data" / "herzog_leonard_2002"
OUT = ROOT / "out" / "validation"
DOC = ROOT / "docs" / "validation.md"
IMAGES = ROOT / "docs" / "images"

#: Time step of every fit and prediction (s); the document reports the effect of halving it.
DT = 1e-3

#: The two recordings: stretch speed (mm/s) -> (export, mapping, isometric +9 mm trial,
#: stretch trials by amplitude in mm).
FILES = {
    3.0: ("Figure6and7A.csv", "figure6and7a.json", "hl44", {3: "hl45", 6: "hl47", 9: "hl50"}),
    9.0: ("Figure7B.csv", "figure7b.json", "hl52", {3: "hl53", 6: "hl55", 9: "hl57"}),
}

#: The staged fit on the 3 mm/s file (docs/tutorial.md): name, model, start, trials, free.
STAGES = (
    ("pee", "h", "cat_soleus", "passive", "pee_p,pee_r"),
    ("elements", "h", "pee", "isometric", "F_o,l_osee"),
    ("activation", "h", "elements", "isometric", "tau_rise,tau_decay,see_s"),
    ("h", "h", "activation", "hl44,stretch", "fv_c_ec,fv_b_ec"),
    ("mh", "mh", "h", "hl44,stretch", "h_ec,f_ec,T_ec"),
    ("mh_permanent", "mh", "h", "hl44,stretch", "h_ec,T_ec,p_ec"),
    ("ed", "ed", "activation", "hl44,stretch", "A,B,C,D"),
)

#: The models compared: label -> (model, the stage whose params.json it uses).
MODELS = {
    "H": ("h", "h"),
    "MH": ("mh", "mh"),
    "MH + permanent": ("mh", "mh_permanent"),
    "ED": ("ed", "ed"),
}

#: RFE window: the last second of stimulation (s).
RFE_WINDOW = 1.0


def _command(argv: list[str]) -> str:
    print("$ muscle-jax " + " ".join(argv), flush=True)
    status = cli.main(argv)
    if status != 0:
        raise SystemExit(f"muscle-jax {argv[0]} failed with status {status}")
    return "muscle-jax " + " ".join(argv)


def _relative(path: Path) -> str:
    """``path`` relative to the project root, from which the commands run (``../shared/...`` for
    the recordings), so that the commands the report prints name no folder of this machine."""
    return os.path.relpath(path, ROOT)


def import_files(reuse: bool) -> dict[float, tuple[Path, str]]:
    """``muscle-jax import`` of both recordings; returns speed -> (dataset folder, command)."""
    out = {}
    for speed, (export, mapping, _, _) in FILES.items():
        folder = OUT / f"hl-{speed:g}mm-s"
        argv = ["import", _relative(EXTERNAL / export), "--mapping", _relative(MAPPINGS / mapping)]
        argv += ["--out", _relative(folder), "--force"]
        out[speed] = (folder, "muscle-jax " + " ".join(argv) if reuse else _command(argv))
    return out


def fit_stages(data: Path, reuse: bool) -> dict[str, tuple[str, dict]]:
    """The staged fit; returns stage -> (command, fit.json). With ``reuse``, the fits already in
    :data:`OUT` are read instead of run again."""
    done: dict[str, tuple[str, dict]] = {}
    for name, model, start, trials, free in STAGES:
        params = _relative(OUT / start / "params.json") if start in done else start
        folder = OUT / name
        argv = ["fit", "--model", model, "--params", params, "--data", _relative(data)]
        argv += ["--trials", trials, "--free", free, "--dt", f"{DT:g}"]
        argv += ["--out", _relative(folder), "--force"]
        command = "muscle-jax " + " ".join(argv) if reuse else _command(argv)
        done[name] = (command, json.loads((folder / "fit.json").read_text()))
    return done


def simulate_all(model: str, params: mj.Params, dataset: mj.Dataset, dt: float) -> dict:
    """Simulated force (N) of every trial, by id, over its own samples."""
    out = {}
    for batch in make_batches(dataset, params):
        force = np.asarray(predict(model, params, batch, {}, dt=dt))
        mask = np.asarray(batch.mask) > 0
        for i, tid in enumerate(batch.ids):
            out[tid] = force[i][mask[i]]
    return out


def _stimulated(trial: mj.Trial) -> np.ndarray:
    """Samples from stimulation onset to its end (none for a passive trial)."""
    return np.asarray(trial.protocol.stimulation) > 0


def _stim_window(trial: mj.Trial) -> np.ndarray:
    """Samples of the last :data:`RFE_WINDOW` seconds of stimulation."""
    t = np.asarray(trial.protocol.time)
    on = np.asarray(trial.protocol.stimulation) > 0
    t_off = t[on][-1]
    return on & (t > t_off - RFE_WINDOW)


def rfe(force: dict, dataset: mj.Dataset, iso: str, stretches: dict) -> dict[int, float]:
    """Residual force enhancement (N) of each stretch amplitude: mean force over the last second
    of stimulation, stretch trial minus the isometric trial at the same final length."""
    trials = {t.id: t for t in dataset.trials}

    def level(tid: str) -> float:
        return float(np.mean(force[tid][_stim_window(trials[tid])]))

    return {amp: level(tid) - level(iso) for amp, tid in stretches.items()}


def _rmse(sim: np.ndarray, meas: np.ndarray) -> float:
    return float(np.sqrt(np.mean((sim - meas) ** 2)))


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_traces(datasets, forces, speed: float, path: Path, title: str) -> None:
    """Measured (grey) and each model's force (N) against time (s), one panel per trial."""
    ds = datasets[speed]
    trials = [t for t in ds.trials if t.info.get("role") != "passive"]
    fig = _figure(11.0, 2.6 * ((len(trials) + 1) // 2))
    axes = fig.subplots((len(trials) + 1) // 2, 2, squeeze=False).ravel()
    for ax, trial in zip(axes, trials, strict=False):
        t = np.asarray(trial.protocol.time)
        ax.plot(t, trial.force, color="0.6", lw=1.5, label="measured")
        for k, label in enumerate(MODELS):
            ax.plot(t, forces[label][speed][trial.id], color=f"C{k}", lw=0.9, label=label)
        ax.set_title(f"{trial.id} ({trial.info.get('role')})", fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("force (N)")
    for ax in axes[len(trials) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    save_figure(fig, path)


def plot_rfe(measured, predicted, path: Path) -> None:
    """Measured and predicted RFE (N) against stretch amplitude (mm), one panel per speed."""
    fig = _figure(10.0, 3.6)
    axes = fig.subplots(1, len(FILES), sharey=True)
    amps = sorted(next(iter(measured.values())))
    width = 0.8 / (len(MODELS) + 1)
    for ax, speed in zip(axes, FILES, strict=True):
        x = np.arange(len(amps))
        ax.bar(x, [measured[speed][a] for a in amps], width, color="0.5", label="measured")
        for k, label in enumerate(MODELS):
            values = [predicted[label][speed][a] for a in amps]
            ax.bar(x + (k + 1) * width, values, width, color=f"C{k}", label=label)
        ax.set_xticks(x + 0.5 * len(MODELS) * width, [f"{a} mm" for a in amps])
        ax.axhline(0.0, color="k", lw=0.6)
        role = "fitted" if speed == 3.0 else "predicted"
        ax.set_title(f"{speed:g} mm/s ({role})", fontsize="medium")
        ax.set_xlabel("stretch amplitude (mm), ending at +9 mm")
    axes[0].set_ylabel("residual force enhancement (N)")
    axes[0].legend(fontsize="small")
    save_figure(fig, path)


def main(argv: list[str]) -> int:
    if not EXTERNAL.is_dir():
        raise SystemExit(f"{EXTERNAL}: the Herzog & Leonard recordings are not there")
    reuse = argv == ["--reuse"]
    if argv and not reuse:
        raise SystemExit("usage: python docs/validation.py [--reuse]")
    start = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    imports = import_files(reuse)
    stages = fit_stages(imports[3.0][0], reuse)
    datasets = {speed: mj.load_dataset(folder) for speed, (folder, _) in imports.items()}

    forces: dict[str, dict] = {}
    halving: dict[str, float] = {}
    for label, (model, stage) in MODELS.items():
        params = mj.load_params(OUT / stage / "params.json", model=model)
        forces[label] = {s: simulate_all(model, params, ds, DT) for s, ds in datasets.items()}
        fine = simulate_all(model, params, datasets[9.0], DT / 2)
        halving[label] = max(
            float(np.max(np.abs(fine[tid] - forces[label][9.0][tid]))) for tid in fine
        )

    rmse = {
        label: {
            s: {t.id: _rmse(forces[label][s][t.id], t.force) for t in ds.trials}
            for s, ds in datasets.items()
        }
        for label in MODELS
    }
    active = {s: {t.id: _stimulated(t) for t in ds.trials} for s, ds in datasets.items()}
    rmse_active = {
        label: {
            s: {
                t.id: _rmse(forces[label][s][t.id][active[s][t.id]], t.force[active[s][t.id]])
                for t in ds.trials
                if active[s][t.id].any()
            }
            for s, ds in datasets.items()
        }
        for label in MODELS
    }
    measured_force = {s: {t.id: t.force for t in ds.trials} for s, ds in datasets.items()}
    measured_rfe = {s: rfe(measured_force[s], datasets[s], FILES[s][2], FILES[s][3]) for s in FILES}
    predicted_rfe = {
        label: {s: rfe(forces[label][s], datasets[s], FILES[s][2], FILES[s][3]) for s in FILES}
        for label in MODELS
    }

    IMAGES.mkdir(parents=True, exist_ok=True)
    plot_traces(
        datasets,
        forces,
        3.0,
        IMAGES / "validation-fit-3mm-s.png",
        "3 mm/s: measured and fitted force",
    )
    plot_traces(
        datasets,
        forces,
        9.0,
        IMAGES / "validation-predict-9mm-s.png",
        "9 mm/s: measured and predicted force (no refitting)",
    )
    plot_rfe(measured_rfe, predicted_rfe, IMAGES / "validation-rfe.png")

    text = render(
        imports, stages, datasets, (rmse, rmse_active), measured_rfe, predicted_rfe, halving
    )
    write_text_atomic(DOC, text)
    print(f"wrote {_relative(DOC)} in {time.perf_counter() - start:.0f} s")
    return 0


def _fmt(x: float, digits: int = 2) -> str:
    return f"{x:+.{digits}f}" if digits and x < 0 else f"{x:.{digits}f}"


def _se(value: float | None) -> str:
    """A standard error; fit.json holds ``null`` for one that is not finite."""
    return "(not determined)" if value is None else f"{value:.2g}"


def _passive_enhancement(datasets) -> dict[float, float]:
    """Measured force (N) over the last second of the 0->9 mm stretch trial minus that of the
    isometric trial at +9 mm, both long after deactivation, per speed."""
    out = {}
    for speed, (_, _, iso, stretches) in FILES.items():
        trials = {t.id: t for t in datasets[speed].trials}
        last = {
            tid: float(
                np.mean(
                    trials[tid].force[
                        trials[tid].protocol.time > trials[tid].protocol.time[-1] - 1.0
                    ]
                )
            )
            for tid in (iso, stretches[9])
        }
        out[speed] = last[stretches[9]] - last[iso]
    return out


def _rmse_table(rmse, datasets, heading: str) -> list[str]:
    """Rows of per-trial RMSE (N), and per file the RMS over the trials the models were fitted
    to (3 mm/s) or predict (9 mm/s)."""
    lines = [
        heading,
        "",
        "| file | trial | role | " + " | ".join(MODELS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in MODELS) + " |",
    ]
    fitted_ids = {"hl44", "hl45", "hl47", "hl50"}
    for speed, ds in datasets.items():
        role = "fitted" if speed == 3.0 else "predicted"
        first = next(iter(MODELS))
        ids = [t.id for t in ds.trials if t.id in rmse[first][speed]]
        for tid in ids:
            trial_role = next(t.info.get("role") for t in ds.trials if t.id == tid)
            cells = " | ".join(f"{rmse[label][speed][tid]:.3f}" for label in MODELS)
            lines.append(f"| {speed:g} mm/s ({role}) | {tid} | {trial_role} | {cells} |")
        pooled = [i for i in ids if speed == 9.0 or i in fitted_ids]
        means = " | ".join(
            f"**{np.sqrt(np.mean([rmse[label][speed][i] ** 2 for i in pooled])):.3f}**"
            for label in MODELS
        )
        lines.append(f"| {speed:g} mm/s | RMS of {', '.join(pooled)} | | {means} |")
    return lines


def render(imports, stages, datasets, rmses, measured_rfe, predicted_rfe, halving) -> str:
    """The text of docs/validation.md."""
    rmse, rmse_active = rmses
    lines = [
        "# Validation on recorded cat soleus (Herzog & Leonard 2002)",
        "",
        "<!-- Made by `python docs/validation.py`; edit that script, not this file. -->",
        "",
        "Data: Herzog W., Leonard T.R. (2002) Force enhancement following stretching of skeletal "
        "muscle: a new mechanism. *J. Exp. Biol.* 205, 1275–1283: cat soleus in situ, "
        "electrically stimulated, stretched by 3, 6 and 9 mm (ending at +9 mm) at 3 and 9 mm/s, "
        "force and length at 100 Hz, read from `../shared/data/external/herzog_leonard_2002/` "
        "(never copied into the project). None of the project's defaults were tuned to them.",
        "",
        "Procedure: the constants are fitted on the **3 mm/s** file only (`Figure6and7A.csv`), "
        "stage by stage as in [tutorial.md](tutorial.md); the **9 mm/s** file (`Figure7B.csv`) "
        "is then predicted with the same constants, without refitting. Each model's history "
        "constants are fitted on the same four trials (isometric at +9 mm and the three "
        "stretches); H, which has no history, gets its eccentric force–velocity constants "
        "fitted instead. Time step "
        f"{DT * 1e3:g} ms; halving it moves no predicted force sample by more than "
        + ", ".join(f"{halving[label]:.3f} N ({label})" for label in MODELS)
        + ".",
        "",
        "Rebuild: `python docs/validation.py` (this run: 2 CPU cores, x86_64, JAX "
        f"{__import__('jax').__version__} on the CPU).",
        "",
        "## Commands",
        "",
        "```sh",
        *[command for _, command in imports.values()],
        *[command for command, _ in stages.values()],
        "```",
        "",
        "## Fitted constants",
        "",
        "| stage | model | trials | fitted (± standard error) | RMSE (N) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, model, _, trials, _ in STAGES:
        doc = stages[name][1]
        fitted = ", ".join(
            f"`{k}` = {v:.4g} ± {_se(doc['stderr'][k])}" for k, v in doc["parameters"].items()
        )
        lines.append(f"| {name} | {model.upper()} | {trials} | {fitted} | {doc['rmse_N']:.3f} |")
    lines += ["", "Warnings of the fits (constants the data do not separate):", ""]
    warned = False
    for name, (_, doc) in stages.items():
        for const, why in (doc.get("not_identifiable") or {}).items():
            lines.append(f"- {name}: `{const}`: {why}")
            warned = True
    if not warned:
        lines.append("- none")

    lines += ["", "## RMSE per trial (N)", ""]
    lines += _rmse_table(
        rmse,
        datasets,
        "Over each whole trial (15 s at 3 mm/s, 13.5 s at 9 mm/s), passive periods included:",
    )
    lines += [""]
    lines += _rmse_table(
        rmse_active,
        datasets,
        "While stimulated only (the force after deactivation holds a passive force enhancement "
        "that none of the models has):",
    )
    lines += [
        "",
        "![3 mm/s: measured and fitted force](images/validation-fit-3mm-s.png)",
        "",
        "![9 mm/s: measured and predicted force](images/validation-predict-9mm-s.png)",
        "",
        "## Residual force enhancement (N)",
        "",
        f"Mean force over the last {RFE_WINDOW:g} s of stimulation of each stretch trial minus "
        "that of the isometric trial at +9 mm, measured and as each model gives it (simulating "
        "both trials).",
        "",
        "| speed | stretch | measured | " + " | ".join(MODELS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in MODELS) + " |",
    ]
    for speed in FILES:
        role = "fitted" if speed == 3.0 else "predicted"
        for amp in sorted(measured_rfe[speed]):
            cells = " | ".join(f"{predicted_rfe[label][speed][amp]:.2f}" for label in MODELS)
            start = 9 - amp
            lines.append(
                f"| {speed:g} mm/s ({role}) | {start}→9 mm | {measured_rfe[speed][amp]:.2f} | "
                f"{cells} |"
            )
    lines += ["", "![Residual force enhancement](images/validation-rfe.png)", ""]
    mh, mhp = stages["mh"][1]["parameters"], stages["mh_permanent"][1]["parameters"]
    h = stages["h"][1]["parameters"]
    lines += [
        "## Reading the results",
        "",
        f"- MH, fitted with `T_ec` free, chose `T_ec` = {mh['T_ec']:.3g} 1/s: its stretch-induced "
        "history barely decays within the 5 s after the stretch, the only way the published, "
        "transient MH can hold an enhancement that lasts. MH with the permanent component "
        f"(`f_ec` kept at Table 1's value) splits it instead: a fraction `p_ec` = {mhp['p_ec']:.2f}"
        f" is kept, the rest decays at `T_ec` = {mhp['T_ec']:.3g} 1/s.",
        "- H has no history; the enhancement it shows comes from its eccentric force–velocity "
        f"branch, which the fit made almost a step (`fv_b_ec` = {h['fv_b_ec']:.2g} `l_oce`/s, "
        f"asymptote `fv_c_ec` = {h['fv_c_ec']:.3g}).",
        "- After deactivation the measured force stays above the passive force of the "
        "isometric trial (passive force enhancement; over the last second of the recordings, "
        + " and ".join(
            f"{v:.1f} N at {s:g} mm/s" for s, v in _passive_enhancement(datasets).items()
        )
        + " after the 9 mm stretch): no "
        "model here has it, since all their history acts through the active state `Q`. That is "
        "most of what remains of the whole-trial RMSE of the stretch trials.",
        "- The fits use data at one speed; the 9 mm/s trials test whether the fitted history "
        "depends on stretch speed the way the models say. Their RMSE while stimulated rises "
        "above that of the fitted 3 mm/s trials mainly around the faster stretch's force peak.",
        "",
    ]
    lines += ["## In numbers", ""]
    for speed in FILES:
        role = "fitted" if speed == 3.0 else "predicted"
        errors = {
            label: np.mean(
                [abs(predicted_rfe[label][speed][a] - m) for a, m in measured_rfe[speed].items()]
            )
            for label in MODELS
        }
        best = min(errors, key=errors.__getitem__)
        lines.append(
            f"- RFE at {speed:g} mm/s ({role}), mean absolute error over the three amplitudes: "
            + ", ".join(f"{label} {errors[label]:.2f} N" for label in MODELS)
            + f"; closest: {best}."
        )
    for speed in FILES:
        grows = [
            label
            for label in MODELS
            if all(
                predicted_rfe[label][speed][a] < predicted_rfe[label][speed][b]
                for a, b in ((3, 6), (6, 9))
            )
        ]
        measured_grows = all(
            measured_rfe[speed][a] < measured_rfe[speed][b] for a, b in ((3, 6), (6, 9))
        )
        lines.append(
            f"- At {speed:g} mm/s the measured RFE "
            + ("grows" if measured_grows else "does not grow")
            + " with stretch amplitude; the models whose RFE grows with it: "
            + (", ".join(grows) if grows else "none")
            + "."
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
