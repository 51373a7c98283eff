"""The paper's figures and its Sect. 4.1 comparison, regenerated from the models and a dataset:
what ``muscle-jax reproduce`` writes (:func:`build_report`, :class:`Report`).

Two kinds of content, kept apart:

- **The models' own behaviour** (Figs 3a, 4, 5 and the seven findings of the paper, model spec
  §7): each model with its default parameter set (:data:`muscle_jax.params.DEFAULT_SETS`, on the
  rat GM elements of Table 3), driven by the paper's protocols (:func:`muscle_jax.paper_ramps`).
  Each finding is a computed statement: numbers from this run, and whether the paper's claim
  holds for them by the same criteria as ``tests/test_findings.py``.
- **The models against a dataset** (Figs 2, 3b and the Sect. 4.1 table): every isokinetic trial
  simulated from its recorded MTC length and stimulation, with its subject's element constants
  (:func:`muscle_jax.subject_muscle`) and the model's default history constants. Errors are
  ``|F_model - F_data|`` (N) where the recorded CE reached ``l_oce`` during the ramp (its length
  from the recorded force through the subject's SEE and PEE; forces interpolated to that time),
  as the paper reads isokinetic force, and just before stimulation ends (a single sample, as
  :class:`muscle_jax.SweepRow` takes it); in % ``F_o`` with the trial's own ``F_o``.

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from muscle_jax.datasets import Dataset, Trial, subject_muscle
from muscle_jax.elements import Muscle
from muscle_jax.errors import DatasetError
from muscle_jax.models import MODELS
from muscle_jax.paper.figures import figure_2, figure_3, figure_4, figure_5a, figure_5b
from muscle_jax.paper.findings import (
    AMPLITUDE_RAMPS,
    Finding,
    amplitude_ramps,
    finding_1,
    finding_2,
    finding_3,
    finding_4,
    finding_5,
    finding_6,
    finding_7,
)
from muscle_jax.paper.runs import (
    ISOKINETIC_ROLE,
    LABEL,
    MODEL_ORDER,
    RampRun,
    TrialRun,
    ce_length_from_force,
    isokinetic_trials,
    optimum_crossing,
    run_ramps,
    run_trials,
)
from muscle_jax.paper.tables import (
    ErrorRow,
    _table,
    error_table,
    error_table_text,
    velocity_table,
)
from muscle_jax.params import DEFAULT_SETS, load_params
from muscle_jax.protocols import Ramp, paper_ramps
from muscle_jax.simulate import DEFAULT_DT


@dataclass(frozen=True)
class Report:
    """What :func:`build_report` makes: ``report.md`` text, its figures by file name, the
    Sect. 4.1 table (overall and per velocity) and the findings."""

    markdown: str
    figures: dict[str, Figure]
    table: list[ErrorRow]
    by_velocity: list[dict[str, float]]
    findings: list[Finding]
    dt: float
    data: str
    note: str

    def document(self) -> dict[str, Any]:
        """The table and findings as one JSON-ready object (units in the keys)."""
        return {
            "data": self.data,
            "dt_s": self.dt,
            "note": self.note,
            "table": [r._asdict() for r in self.table],
            "by_velocity": self.by_velocity,
            "findings": [
                {
                    "number": f.number,
                    "claim": f.claim,
                    "figure": f.figure,
                    "evidence": f.evidence,
                    "holds": bool(f.holds),
                    "reason": f.reason,
                    "values": {k: float(v) for k, v in f.values.items()},
                }
                for f in self.findings
            ],
        }


def _sample(trial: Trial, t: float) -> int:
    """The index of the sample at time ``t`` (s), which must lie in the recording."""
    time = np.asarray(trial.protocol.time)
    k = round((t - time[0]) / trial.protocol.sample_dt)
    if not 0 <= k < len(time):
        raise DatasetError(f"trial {trial.id!r}: {t:g} s lies outside the recording")
    return k


def _recorded_optimum(dataset: Dataset, trial: Trial, ramp: Ramp, base: Muscle) -> float:
    """When the recorded muscle's CE reached its ``l_oce`` during the ramp (s): its CE length from
    the recorded force through the subject's SEE and PEE, as the paper's experiments infer it."""
    muscle = subject_muscle(dataset, trial, base)
    l_ce = ce_length_from_force(muscle, trial.protocol.l_m, trial.force)
    try:
        return optimum_crossing(
            trial.protocol.time, l_ce, float(muscle.l_oce), ramp.start, ramp.end
        )
    except ValueError as exc:
        raise DatasetError(f"trial {trial.id!r}: {exc}") from None


def _same_ramp(a: Ramp, b: Ramp) -> bool:
    return all(
        math.isclose(x, y, abs_tol=1e-9)
        for x, y in ((a.velocity, b.velocity), (a.duration, b.duration), (a.after, b.after))
    )


def fig2_runs(runs: Sequence[TrialRun]) -> tuple[str | None, list[TrialRun]]:
    """The first subject (in dataset order) with a trial for each of Fig. 2's ramps, and those
    trials; ``(None, [])`` if no subject has them all."""
    wanted = list(paper_ramps("fig2").values())
    subjects = list(dict.fromkeys(r.trial.subject for r in runs))
    for subject in subjects:
        mine = [r for r in runs if r.trial.subject == subject]
        found = [next((r for r in mine if _same_ramp(r.ramp, w)), None) for w in wanted]
        chosen = [r for r in found if r is not None]
        if len(chosen) == len(wanted):
            return subject, chosen
    return None, []


def finding_text(f: Finding) -> str:
    """One finding as the report states it: claim, evidence, verdict, and why, where it is not
    reproduced."""
    why = f" Why: {f.reason}" if f.reason else ""
    return f"**Finding {f.number}.** {f.claim} — {f.evidence} **{f.verdict}.**{why}"


def _findings_text(findings: Sequence[Finding]) -> str:
    return "\n\n".join(finding_text(f) for f in findings)


def _ramp_list(name: str) -> str:
    ramps = paper_ramps(name)
    return ", ".join(
        f"{r.velocity:+g} mm/s for {r.duration:g} s, {1000 * r.after:g} ms after-period"
        for r in ramps.values()
    )


@dataclass(frozen=True)
class _Context:
    command: str
    data: str
    dt: float
    params_names: dict[str, str]
    trials: int
    subjects: list[str]

    def model_inputs(self, protocols: str) -> str:
        sets = ", ".join(f"{LABEL[m]} `{self.params_names[m]}`" for m in MODEL_ORDER)
        return (
            f"Made by `{self.command}`. Inputs: the default parameter sets ({sets}; rat GM "
            f"elements of Table 3), {protocols}, ramps centred on the optimum MTC length, "
            f"1 kHz samples, dt = {self.dt:g} s."
        )

    def data_inputs(self) -> str:
        sets = ", ".join(f"{LABEL[m]} `{self.params_names[m]}`" for m in MODEL_ORDER)
        return (
            f"Made by `{self.command}`. Inputs: the dataset `{self.data}` ({self.trials} trials "
            f"with role `{ISOKINETIC_ROLE}`, subjects {', '.join(self.subjects)}), each trial "
            "simulated from its recorded MTC length and stimulation with its subject's element "
            f"constants (`muscle_jax.subject_muscle`) on the default parameter sets ({sets}), "
            f"dt = {self.dt:g} s."
        )


def _data_note(dataset: Dataset) -> str:
    gen = dataset.generator or {}
    model = gen.get("model")
    if not dataset.synthetic:
        return (
            f"The data ({dataset.muscle}) are recorded: the errors below measure each model "
            "against muscle."
        )
    text = "The reference data are synthetic, not measurements."
    if isinstance(model, str) and model in MODELS:
        noise = gen.get("noise_sd_N")
        text += f" They were generated by the {LABEL.get(model, model)} model" + (
            f" (parameter set `{gen['parameter_set']}`)" if "parameter_set" in gen else ""
        )
        if isinstance(noise, int | float) and not isinstance(noise, bool):
            floor = noise * math.sqrt(2 / math.pi)
            text += (
                f" with Gaussian noise of SD {noise:g} N added to the force, so a model that "
                f"matched them exactly would still show a mean absolute error of about "
                f"{floor:.3f} N (SD sqrt(2/pi)) at single samples"
            )
        name = LABEL.get(model, model)
        others = " and ".join(LABEL[m] for m in MODEL_ORDER if m != model)
        text += (
            f". {name}'s error is therefore the noise floor, not a validation; {others}'s "
            f"errors measure how well they imitate {name}, not how well they describe muscle."
        )
    return text


def build_report(
    dataset: Dataset,
    *,
    data: str,
    command: str,
    dt: float = DEFAULT_DT,
    progress: bool = False,
) -> Report:
    """Simulate the paper's protocols and ``dataset``'s isokinetic trials with each model's
    default parameter set; return the report, its figures, the Sect. 4.1 table and the findings.

    Args:
      data: how the report names the dataset (its path as given).
      command: the command that made the report, named in every caption.
      dt: integration step (s).
      progress: show a progress bar (tqdm) on stderr.
    """
    trials = isokinetic_trials(dataset)
    params = {m: load_params(None, model=m) for m in MODEL_ORDER}
    F_o = {m: float(p.muscle.F_o) for m, p in params.items()}
    groups = {
        "fig3": paper_ramps("fig3"),
        "fig4": paper_ramps("fig4"),
        "amp": amplitude_ramps(),
        "fig5a": paper_ramps("fig5a"),
        "fig5b": paper_ramps("fig5b"),
    }
    # One compiled call per model for the short recordings and one for the long ones.
    plan = {
        "h": (("fig3",), ("fig5b",)),
        "mh": (("fig3", "fig4", "amp"), ("fig5a", "fig5b")),
        "ed": (("fig3", "fig4", "amp"), ("fig5a", "fig5b")),
    }
    runs: dict[str, dict[str, dict[str, RampRun]]] = {m: {} for m in MODEL_ORDER}
    simulated: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}

    def paper(model: str, names: Sequence[str]) -> Callable[[], None]:
        def run() -> None:
            ramps = {f"{g}/{n}": r for g in names for n, r in groups[g].items()}
            done = run_ramps(model, params[model], ramps, dt=dt)
            for g in names:
                runs[model][g] = {n: done[f"{g}/{n}"] for n in groups[g]}

        return run

    def data_trials(model: str) -> Callable[[], None]:
        def run() -> None:
            simulated[model] = run_trials(model, params[model], dataset, trials, dt=dt)

        return run

    stages = []
    for model in MODEL_ORDER:
        short, long = plan[model]
        stages.append((f"{LABEL[model]}: paper protocols", paper(model, short)))
        stages.append((f"{LABEL[model]}: long after-periods", paper(model, long)))
        stages.append((f"{LABEL[model]}: {len(trials)} dataset trials", data_trials(model)))
    bar = tqdm(stages, desc="reproduce", unit="stage", leave=False, disable=not progress)
    for label, stage in bar:
        bar.set_postfix_str(label)
        stage()

    trial_runs = [
        TrialRun(
            trial=t,
            ramp=r,
            F_o=float(subject_muscle(dataset, t, params["mh"].muscle).F_o),
            t_opt=_recorded_optimum(dataset, t, r, params["mh"].muscle),
            after=_sample(t, r.stim_off),
            F={m: simulated[m][t.id][0] for m in MODEL_ORDER},
            F_ref={m: simulated[m][t.id][1] for m in MODEL_ORDER},
        )
        for t, r in trials
    ]
    table = error_table(trial_runs, DEFAULT_SETS)
    by_velocity = velocity_table(trial_runs)
    fig3 = {m: runs[m]["fig3"] for m in MODEL_ORDER}
    fig4 = {m: runs[m]["fig4"] for m in ("mh", "ed")}
    amp = {m: runs[m]["amp"] for m in ("mh", "ed")}
    fig5a = {m: runs[m]["fig5a"]["-35 mm/s, long after-period"] for m in ("mh", "ed")}
    fig5b = {m: runs[m]["fig5b"] for m in MODEL_ORDER}
    findings = [
        finding_1(fig5b["h"], params["h"]),
        finding_2(fig3, F_o),
        finding_3(amp, F_o),
        finding_4(fig4),
        finding_5(fig5a, params),
        finding_6(fig3["ed"], params["ed"]),
        finding_7(fig3, F_o["ed"]),
    ]
    subject, fig2 = fig2_runs(trial_runs)
    figures = {
        "fig2.png": figure_2(fig2, subject),
        "fig3.png": figure_3(fig3, trial_runs),
        "fig4.png": figure_4(fig4, amp),
        "fig5a.png": figure_5a(fig5a, params["ed"]),
        "fig5b.png": figure_5b(fig5b, F_o["h"]),
    }
    ctx = _Context(
        command=command,
        data=data,
        dt=dt,
        params_names=dict(DEFAULT_SETS),
        trials=len(trial_runs),
        subjects=sorted({str(r.trial.subject) for r in trial_runs}),
    )
    note = _data_note(dataset)
    markdown = _markdown(ctx, note, table, by_velocity, findings, subject, fig2)
    return Report(markdown, figures, table, by_velocity, findings, dt, data, note)


def _markdown(
    ctx: _Context,
    note: str,
    table: Sequence[ErrorRow],
    by_velocity: Sequence[dict[str, float]],
    findings: Sequence[Finding],
    subject: str | None,
    fig2: Sequence[TrialRun],
) -> str:
    by_number = {f.number: f for f in findings}

    def shown(*numbers: int) -> str:
        return _findings_text([by_number[n] for n in numbers])

    held = sum(f.holds for f in findings)
    summary = _table(
        ("finding", "what the paper found", "figure", "this run"),
        [[str(f.number), f.claim, f.figure, f.verdict] for f in findings],
    )
    velocity_header = ["ramp velocity (mm/s)", "trials"]
    velocity_header += [f"{LABEL[m]} at l_oce (N)" for m in MODEL_ORDER]
    velocity_header += [f"{LABEL[m]} after-period (N)" for m in MODEL_ORDER]
    velocity_rows = [
        [f"{row['velocity_mm_s']:+g}", f"{row['trials']:g}"]
        + [f"{row[f'{m}_mid_N']:.3f}" for m in MODEL_ORDER]
        + [f"{row[f'{m}_after_N']:.3f}" for m in MODEL_ORDER]
        for row in by_velocity
    ]
    if subject is None:
        fig2_text = (
            "The dataset has no subject with trials at both Fig. 2 ramps ("
            + _ramp_list("fig2")
            + "), so this figure is empty."
        )
    else:
        fig2_text = (
            f"Virtual muscle {subject} (one muscle, not a mean): trials "
            + ", ".join(f"`{r.trial.id}`" for r in fig2)
            + ". Grey points: the reference data; solid lines: the models; dashed: each model's "
            "purely isometric contraction at the ramp's final length with the same stimulation "
            "(the dataset holds no isometric trial at that length). Dotted verticals: ramp start, "
            "ramp end, end of stimulation. "
        )
    sections = [
        "# Ettema & Meijer's figures, regenerated",
        f"Made by `{ctx.command}` (the output folder and `--force` change nothing in it), "
        f"dt = {ctx.dt:g} s. Units: s, mm, N, mm/s; shortening is negative; `F_o` is the "
        "maximal isometric force (11.5 N for the default rat GM elements).",
        "Figures 3A, 4 and 5 and the seven findings are the models' own behaviour: each model "
        "with its default parameter set on the rat GM elements of Table 3, driven by the paper's "
        "protocols (`muscle_jax.paper_ramps`). Figures 2 and 3B and the Sect. 4.1 table compare "
        f"the models with the dataset `{ctx.data}`: each of its {ctx.trials} isokinetic trials "
        "simulated from its recorded MTC length and stimulation, with its subject's element "
        "constants and the model's default history constants.",
        f"> {note}",
        f"## The seven findings ({held} of {len(findings)} hold)",
        "Each is checked on this run's numbers by the paper's own claim, with the criteria of "
        "`tests/test_findings.py` (the paper's numbers where it gives one: 50 ms for finding 1, "
        "30 mm/s for finding 7), and stated in full beside the figure that shows it; one that "
        'fails reads "not reproduced" and says why. Isokinetic force is read, as in the paper, '
        "where the CE reaches its optimum length `l_oce` during the ramp (interpolated between "
        "samples); the after-period reference is the isometric contraction at the ramp's final "
        'length with the same stimulation ("the isometric force at the new length"); the '
        "force-velocity reference is the isometric force with the CE at `l_oce`, `F_o` plus the "
        "PEE's force at the optimum MTC length.",
        summary,
        "## Fig. 2: force traces at -27 and +8 mm/s",
        "![Fig. 2](fig2.png)",
        f"*Fig. 2.* {fig2_text}{ctx.data_inputs()}",
        "Fig. 2 shows the force falling during shortening and rising during stretch, and each "
        "history model's after-period force staying off its isometric reference; whether H's "
        "returns to it is checked over a longer after-period in Fig. 5B (finding 1).",
        "## Fig. 3: force against ramp velocity",
        "![Fig. 3](fig3.png)",
        "*Fig. 3.* Left: MTC force when the CE reaches `l_oce` during the ramp (for the data: "
        "when the recorded muscle's did, every model read at that time); right: force just "
        "before stimulation ends, with "
        "each model's purely isometric force at the same final length and time (dashed). "
        "(A) "
        + ctx.model_inputs('the ramps `paper_ramps("fig3")` (' + _ramp_list("fig3") + ")")
        + " (B) Points: the reference data, each trial (grey) and the mean ± SD over the muscles "
        f"(black); lines: each model's mean over the same trials. {ctx.data_inputs()}",
        shown(2, 6, 7),
        "## Fig. 4: equal distance at two speeds",
        "![Fig. 4](fig4.png)",
        "*Fig. 4.* (A, B) 4 mm of shortening in 0.1 s and in 0.2 s, MH and ED; grey: the "
        "isometric contraction at the final length, stimulated as long; dots: the forces just "
        "before stimulation ends. (C), not in the paper: depression after shortening at "
        f"{AMPLITUDE_RAMPS['shortening'][0]:g} mm/s and enhancement after stretch at "
        f"{AMPLITUDE_RAMPS['stretch'][0]:+g} mm/s against ramp amplitude, 50 ms after-period. "
        + ctx.model_inputs(
            'the ramps `paper_ramps("fig4")` (' + _ramp_list("fig4") + ") and, for (C), "
            "`muscle_jax.paper.findings.amplitude_ramps()`"
        ),
        shown(4, 3),
        "## Fig. 5A: a long isometric after-period",
        "![Fig. 5A](fig5a.png)",
        "*Fig. 5A.* (A) force traces of MH and ED, dashed: isometric at the final length; (B) "
        "force minus isometric reference, and ED's permanent term `F_o Q D ΔX_D` (dotted). "
        + ctx.model_inputs('the ramp `paper_ramps("fig5a")` (' + _ramp_list("fig5a") + ")"),
        shown(5),
        "## Fig. 5B: shortening and stretch, 600 ms after-period",
        "![Fig. 5B](fig5b.png)",
        "*Fig. 5B.* Force minus the isometric reference for H, MH and ED; grey band: ±1 % `F_o`, "
        'from 50 ms after the ramp (the paper\'s "within about 50 ms") to the end of '
        "stimulation. "
        + ctx.model_inputs('the ramps `paper_ramps("fig5b")` (' + _ramp_list("fig5b") + ")"),
        shown(1),
        "## Errors against the reference data, after Sect. 4.1",
        "Absolute difference between simulated and recorded force, |F_model - F_data|, where "
        "the recorded CE reached `l_oce` during the ramp (interpolated) and just before "
        "stimulation ends (a single sample), over the dataset's "
        f"{ctx.trials} isokinetic trials; % `F_o` with each trial's own `F_o`. "
        + ctx.data_inputs(),
        error_table_text(table),
        "Mean absolute error per ramp velocity (N):",
        _table(velocity_header, velocity_rows),
    ]
    return "\n\n".join(sections) + "\n"
