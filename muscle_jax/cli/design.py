"""``muscle-jax design``: choose the trials that tell a model's constants apart, by Fisher
information (:mod:`fitting.design`); design.json, manifest.json, design.png."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from fitting.design import (
    CRITERIA,
    DEFAULT_NOISE_N,
    candidate_grid,
    design,
    final_budget,
    manifest,
    max_correlation,
    random_candidates,
    reference_design,
    screening_budget,
    validate_request,
)
from fitting.design_check import Check, check, check_budget
from fitting.design_space import most_design_samples, most_design_trials
from muscle_jax.cli.options import (
    REFERENCE_DATA,
    UsageError,
    add_cores,
    add_model_and_params,
    check_request,
    command_line,
    finite_tree,
    mesh,
    path_arg,
    seed_arg,
    setup,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs
from muscle_jax.datasets import load_dataset
from muscle_jax.files import read_input_bytes, write_text_atomic
from muscle_jax.params import MAX_FILE_BYTES
from muscle_jax.plotting import plot_design, save_figure
from muscle_jax.simulate import DEFAULT_DT

#: The files the command writes into its output folder.
RESULT_FILES = ("design.json", "manifest.json", "design.png")
#: The constants of interest when ``--free`` is not given.
DEFAULT_FREE = {
    "h": ("fv_k", "fv_vmax", "fv_c_ec", "fv_b_ec"),
    "mh": ("T_ec", "T_co", "h_ec", "f_ec"),
    "ed": ("A", "B", "C", "D", "xi_ec"),
}


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "design",
        allow_abbrev=False,
        help="choose the trials that best determine model constants: design.json, "
        "manifest.json, design.png",
        description="Choose, from a grid of candidate protocols (ramps and steps, ramp "
        "sequences, small sinusoids of 1-200 Hz, work loops, isometric contractions), the set "
        "of trials whose Fisher information about the free constants is largest (D-optimal by "
        "default), and compare its predicted standard errors with those of a reference design "
        "(one subject's trials of --data: the paper's 14 protocols). docs/design.md.",
    )
    add_model_and_params(parser, "the current best guess of the constants")
    parser.add_argument(
        "--free",
        metavar="NAMES",
        help="comma-separated constants of interest (default: "
        + "; ".join(f"{m}: {','.join(f)}" for m, f in sorted(DEFAULT_FREE.items()))
        + ")",
    )
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument(
        "--trials", type=int, metavar="N", help="trials to choose (default: as the reference)"
    )
    budget.add_argument(
        "--seconds", type=float, metavar="S", help="total recording time to fill instead (s)"
    )
    parser.add_argument(
        "--noise",
        metavar="SD|FIT.json",
        help=f"force noise SD (N), or a fit.json whose rmse_N gives it (default {DEFAULT_NOISE_N})",
    )
    parser.add_argument(
        "--prior",
        type=path_arg,
        metavar="FILE",
        help='JSON {"name": {"mean": M, "sd": S}, ...}: a Bayesian design, the criterion '
        "averaged over draws from it",
    )
    parser.add_argument("--draws", type=int, default=8, help="prior draws (%(default)s)")
    parser.add_argument(
        "--criterion",
        choices=CRITERIA,
        default="D",
        help="D (log det of the information, default), A (sum of relative variances) or se "
        "(relative variances of --targets)",
    )
    parser.add_argument("--targets", metavar="NAMES", help="the constants of --criterion se")
    parser.add_argument(
        "--candidates",
        type=int,
        metavar="N",
        help="N random candidates from the candidate space instead of its regular grid",
    )
    parser.add_argument(
        "--data",
        type=path_arg,
        metavar="DIR",
        help="dataset whose --subject's trials are the reference design, and whose element "
        "constants the candidates use (default: the reference dataset data/rat_gm)",
    )
    parser.add_argument("--subject", help="the reference subject (default: the first)")
    parser.add_argument(
        "--check",
        type=int,
        metavar="K",
        help="simulate both designs with noise, fit each K times, report the realised SE",
    )
    parser.add_argument("--seed", type=seed_arg, default=0, help="seed of draws and noise")
    parser.add_argument("--dt", type=float, default=DEFAULT_DT, metavar="S", help="time step (s)")
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (out/design-<model>)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument("--json", action="store_true", help="print design.json on stdout too")
    add_cores(parser)


def _names(text: str | None) -> list[str]:
    return [n.strip() for n in (text or "").split(",") if n.strip()]


def noise_level(text: str | None) -> float:
    """The noise SD (N) of ``--noise``: a number, or the ``rmse_N`` of a fit.json."""
    if text is None:
        return DEFAULT_NOISE_N
    try:
        value = float(text)
    except ValueError:
        raw = read_input_bytes(text, what="fit.json", limit=MAX_FILE_BYTES, error=UsageError)
        try:
            value = float(json.loads(raw)["rmse_N"])
        except (ValueError, KeyError, TypeError):
            raise UsageError(
                f"--noise {text}: neither a number (N) nor a fit.json with rmse_N"
            ) from None
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"--noise must be a positive SD in N, got {text}")
    return value


def _prior(path: Path | None) -> dict[str, tuple[float, float]] | None:
    if path is None:
        return None
    raw = read_input_bytes(path, what="prior file", limit=MAX_FILE_BYTES, error=UsageError)
    try:
        doc = json.loads(raw)
        return {k: (float(v["mean"]), float(v["sd"])) for k, v in doc.items()}
    except (ValueError, KeyError, TypeError, AttributeError):
        raise UsageError(
            f'--prior {path}: expected {{"name": {{"mean": M, "sd": S}}, ...}}'
        ) from None


def run(args: argparse.Namespace) -> int:
    params, params_name, out = setup(args, "design")
    free = _names(args.free) or list(DEFAULT_FREE[args.model])
    for name, value in (("--trials", args.trials), ("--check", args.check)):
        if value is not None and value < 1:
            raise UsageError(f"{name} must be at least 1, got {value}")
    if args.check is not None and args.check < 2:
        raise UsageError("--check needs at least 2 fits to give a standard deviation")
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UsageError(f"--seconds must be a positive number of seconds, got {args.seconds}")
    if args.candidates is not None and args.candidates < 1:
        raise UsageError(f"--candidates must be at least 1, got {args.candidates}")
    if args.draws < 1:
        raise UsageError(f"--draws must be at least 1, got {args.draws}")
    noise = noise_level(args.noise)
    prior = _prior(args.prior)
    validate_request(args.model, params, free, args.criterion, _names(args.targets) or None, prior)
    # The whole screening pass (every candidate, at every prior draw) is checked against the
    # limits before any candidate is drawn, and so are the second pass of the chosen and the
    # reference trials at --dt and one pass of --check's fits. The grid's
    # lengths do not depend on the muscle; design() builds it again for the reference's.
    screened = candidate_grid(params.muscle) if args.candidates is None else args.candidates
    count = screened if isinstance(screened, int) else len(screened)
    draws = args.draws if prior is not None else 1
    check_request(args, screening_budget(screened, len(free), draws=draws, dt=args.dt))
    data_dir = args.data if args.data is not None else REFERENCE_DATA
    dataset = load_dataset(data_dir)
    reference = reference_design(dataset, params.muscle, args.subject)
    params = params._replace(muscle=reference.muscle)
    trials = args.trials if args.trials is not None or args.seconds else len(reference.specs)
    if trials is not None and trials > count:
        raise UsageError(
            f"--trials {trials}: more than the {count:,} candidates to choose from"
            if args.trials is not None
            else f"{count:,} candidates: fewer than the reference design's {trials} trials; "
            "give --trials N"
        )
    most = most_design_trials(count, trials=trials, seconds=args.seconds)
    recorded = [len(p.time) for p in reference.protocols]
    check_request(args, final_budget(most, recorded, len(free), dt=args.dt))
    if args.check is not None:
        samples = most_design_samples(count, trials=trials, seconds=args.seconds)
        designs = [(most, samples), (len(recorded), sum(recorded))]
        check_request(args, check_budget(args.check, designs, len(free), dt=args.dt))
    target = claim_out(args, out, RESULT_FILES, command_inputs(args, dataset))
    candidates = (
        None
        if args.candidates is None
        else random_candidates(params.muscle, args.candidates, seed=args.seed)
    )
    device_mesh = mesh(args, 256)
    result = design(
        args.model,
        params,
        free,
        trials=trials if args.seconds is None else None,
        seconds=args.seconds,
        noise_N=noise,
        candidates=candidates,
        reference=reference,
        criterion=args.criterion,
        targets=_names(args.targets) or None,
        prior=prior,
        draws=args.draws,
        seed=args.seed,
        dt=args.dt,
        mesh=device_mesh,
    )
    command = command_line(args)
    ref = result.reference
    doc = {
        "model": args.model,
        "free": list(result.free),
        "chosen": result.chosen,
        "predicted_stderr": result.predicted.stderr,
        "reference_stderr": ref.stderr if ref else None,
        "predicted_correlation": result.predicted.correlation,
        "reference_correlation": ref.correlation if ref else None,
        "seconds": result.seconds,
        "values": result.values,
        "noise_N": noise,
        "criterion": result.criterion,
        "gains": result.gains,
        "candidates": result.candidates,
        "candidates_failed": result.failed,
        "exchanges": result.exchanges,
        "max_abs_correlation": max_correlation(result.predicted.correlation),
        "reference_max_abs_correlation": max_correlation(ref.correlation) if ref else None,
        "stderr_ratio_geometric_mean": _geometric_ratio(result.predicted.stderr, ref.stderr)
        if ref
        else None,
        "reference": {"data": str(data_dir), "subject": reference.subject},
        "params": str(params_name),
        "dt_s": args.dt,
        "command": command,
    }
    if args.check is not None:
        started = time.perf_counter()
        mine = check(
            args.model,
            params,
            result.chosen_protocols,
            free,
            repeats=args.check,
            noise_N=noise,
            seed=args.seed,
            dt=args.dt,
        )
        theirs = check(
            args.model,
            params,
            reference.protocols,
            free,
            repeats=args.check,
            noise_N=noise,
            seed=args.seed + 1,
            dt=args.dt,
        )
        doc["realised_stderr"] = mine.stderr
        doc["realised_reference_stderr"] = theirs.stderr
        doc["check"] = {
            "fits": args.check,
            "converged": mine.converged,
            "reference_converged": theirs.converged,
            "seconds": time.perf_counter() - started,
            "stops": _stops(mine),
            "reference_stops": _stops(theirs),
        }
    doc = finite_tree(doc)
    muscle = dataset.muscle
    man = manifest(
        result,
        muscle=muscle,
        subject=reference.subject,
        overrides=reference.overrides,
        command=command,
    )
    labels = [f"{i + 1}: {_label(s)}" for i, s in enumerate(result.chosen)]
    figure = plot_design(
        labels,
        [p.time for p in result.chosen_protocols],
        [p.l_m for p in result.chosen_protocols],
        [p.stimulation for p in result.chosen_protocols],
        result.gains,
        list(result.free),
        result.predicted.stderr,
        ref.stderr if ref else {},
        title=f"{args.model.upper()} design for {', '.join(result.free)} "
        f"({shown(params_name)}, noise {noise:g} N)",
    )
    files = target.write(
        {
            "design.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
            "manifest.json": lambda path: write_text_atomic(path, json.dumps(man, indent=2) + "\n"),
            "design.png": lambda path: save_figure(figure, path),
        }
    )
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{args.model.upper()} design: {len(result.chosen)} of {result.candidates} "
            f"candidates in {result.seconds:.1f} s"
        )
        for label in labels:
            print(f"  {label}")
        for n in result.free:
            line = f"  {n:>8}  SE {result.predicted.stderr[n]:.4g}"
            if ref:
                line += f"  (reference {ref.stderr[n]:.4g})"
            print(line)
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _stops(result: Check) -> list[dict]:
    """Each fit of a check: its trial points, whether it converged, why it stopped, its time."""
    each = zip(result.steps, result.each_converged, result.messages, result.seconds, strict=True)
    return [{"steps": n, "converged": c, "message": m, "seconds": s} for n, c, m, s in each]


def _geometric_ratio(se: dict[str, float], ref: dict[str, float]) -> float:
    """The geometric mean of ``ref / se`` over the constants: how many times smaller."""
    return float(np.exp(np.mean([np.log(ref[n] / se[n]) for n in se])))


def _label(spec: dict) -> str:
    """A short description of a protocol object."""
    kind = spec["kind"]
    if kind == "isokinetic":
        return f"ramp {spec['velocity_mm_s']:+.4g} mm/s over {spec['amplitude_mm']:.3g} mm"
    if kind == "ramp_sequence":
        v = ", ".join(f"{r['velocity_mm_s']:+.3g}" for r in spec["ramps"])
        return f"ramps {v} mm/s, hold {spec['hold_s'] * 1e3:.0f} ms"
    if kind == "sinusoid":
        return f"sinusoid {spec['frequency_Hz']:.3g} Hz, {spec['amplitude_mm']:.3g} mm"
    if kind == "work_loop":
        return (
            f"work loop {spec['frequency_Hz']:.3g} Hz, phase {spec['phase']:.2f}, "
            f"{spec['pulses_per_cycle']} pulses"
        )
    return (
        f"isometric {spec.get('l_m_mm', 0):.4g} mm, {spec['stim_off_s'] - spec['stim_on_s']:.2f} s"
    )
