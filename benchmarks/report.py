"""The benchmark results (``run.py``'s JSON document) as Markdown tables: a summary, then one
table per benchmark."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from common import COMPARE_BATCH, FINE_DT, GRADIENT_BATCH, MODELS

from muscle_jax.simulate import DEFAULT_DT


def _row(*cells: Any) -> str:
    """One Markdown table row."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header: Sequence[str], rows: list[str]) -> list[str]:
    """A Markdown table: header, rule, rows and a blank line."""
    return [_row(*header), _row(*["---"] * len(header)), *rows, ""]


def tables(r: dict) -> str:
    """The results as Markdown: a summary, then one table per benchmark."""
    n = str(COMPARE_BATCH)
    cps = r["contractions_per_s"]
    opensim = r["opensim"]
    fit = r["fit"]
    single, split = r["forward_one_device_s"], r["forward_split_s"]
    summary = [
        _row(
            f"forward, batch {n} ({m}): s, contractions/s",
            f"{r['forward_s'][m][n]:.4f}, {cps[m][n]:,.0f} (one device: {single[m][n]:.4f} s)",
        )
        for m in MODELS
    ]
    summary += [
        _row(f"value and gradient / forward, batch {GRADIENT_BATCH} ({m})", f"{v:.2f}")
        for m, v in r["grad_over_forward"].items()
    ]
    summary += [
        _row(f"value and gradient / forward, batch {COMPARE_BATCH} ({m})", f"{v:.2f}")
        for m, v in r["grad_over_forward_1024"].items()
    ]
    for m, v in r["speedup_vs_scipy"].items():
        worst = r["scipy"]["models"][m]["max_force_difference_by_dt_s"][f"{DEFAULT_DT:g}"]
        summary.append(_row(f"speed-up over SciPy LSODA ({m}, batch {n})", f"{v:.1f}"))
        summary.append(
            _row(
                f"max force difference from SciPy ({m})",
                f"{worst['N']:.4f} N ({worst['pct_Fo']:.3f} % F_o)",
            )
        )
    if r["speedup_vs_opensim"] is None:
        summary.append(_row("speed-up over OpenSim", f"n/a: {opensim['reason']}"))
    else:
        for k, v in r["speedup_vs_opensim"].items():
            summary.append(_row(f"speed-up over OpenSim Millard ({k}, H at batch {n})", f"{v:.1f}"))
    summary.append(
        _row(
            "ED fit speed-up over SciPy least_squares, lm (lbfgs)",
            f"{fit['speedup']:.2f} ({fit['speedup_lbfgs']:.2f})",
        )
    )
    summary.append(
        _row(
            "ED fit final loss, lm / lbfgs / SciPy (N²)",
            f"{fit['jax']['loss_N2']:.10g} / {fit['jax_lbfgs']['loss_N2']:.10g} / "
            f"{fit['scipy']['loss_N2']:.10g}",
        )
    )
    lines = [
        f"Benchmarks ({r['mode']} run, {r['date']}, {r['runtime_s']:.0f} s; {r['batch_split']})",
        "",
    ]
    lines += _table(("figure", "value"), summary)

    lines += [
        "Forward simulation: isokinetic ramps, 0.35 s at dt 0.1 ms "
        f"({r['ce_steps_per_contraction']} CE steps each)",
        "",
    ]
    rows = []
    for m in MODELS:
        for b in r["forward_s"][m]:
            rows.append(
                _row(
                    m,
                    b,
                    f"{r['forward_s'][m][b]:.4g}",
                    f"{r['forward_median_s'][m][b]:.4g}",
                    f"{r['forward_compile_s'][m][b]:.2f}",
                    f"{cps[m][b]:,.0f}",
                    f"{r['ce_steps_per_s'][m][b]:.3g}",
                    f"{single[m][b]:.4g}",
                    f"{split[m][b]:.4g}" if b in split[m] else "-",
                )
            )
    header = (
        "model",
        "batch",
        "min (s)",
        "median (s)",
        "compile (s)",
        "contractions/s",
        "CE steps/s",
        "one device, min (s)",
        "split across every device, min (s)",
    )
    lines += _table(header, rows)

    lines += [
        "Parameters as arguments (as above) against parameters folded into the compiled code",
        "",
    ]
    rows = []
    for m in MODELS:
        for b, folded in r["forward_params_folded_s"][m].items():
            plain = r["forward_s"][m][b]
            rows.append(_row(m, b, f"{plain:.4g}", f"{folded:.4g}", f"{plain / folded:.2f}"))
    lines += _table(("model", "batch", "arguments (s)", "constants (s)", "ratio"), rows)

    g = r["gradient"]
    lines += [
        f"Fitting loss over {g['batch']} contractions on {g['devices']} device(s): value and "
        "gradient against value",
        "",
    ]
    rows = [
        _row(
            m,
            f"{', '.join(d['free'])} ({d['mode']} mode)",
            f"{d['loss_s']['min_s']:.4g} / {d['loss_s']['median_s']:.4g}",
            f"{d['value_and_grad_s']['min_s']:.4g} / {d['value_and_grad_s']['median_s']:.4g}",
            f"{d['ratio']:.2f}",
            f"{d['compile_loss_s']:.2f} / {d['compile_value_and_grad_s']:.2f}",
            f"{d['reverse']['ratio']:.2f}" if "reverse" in d else "-",
        )
        for m, d in g["models"].items()
    ]
    header = (
        "model",
        "free",
        "loss min / median (s)",
        "value and gradient min / median (s)",
        "ratio",
        "compile loss / v&g (s)",
        "ratio, reverse mode",
    )
    lines += _table(header, rows)

    s = r["scipy"]
    lines += [f"SciPy baseline: {s['integrator']}; {s['contractions_timed']} ramps", ""]
    rows = []
    for m, d in s["models"].items():
        coarse, fine = (
            d["max_force_difference_by_dt_s"][f"{dt:g}"] for dt in (DEFAULT_DT, FINE_DT)
        )
        per = d["seconds_per_contraction"]
        rows.append(
            _row(
                m,
                f"{per['min_s'] * 1e3:.2f} / {per['median_s'] * 1e3:.2f}",
                f"{d['contractions_per_s']:.1f}",
                f"{cps[m][n]:,.0f}",
                f"{d['speedup']:.1f}",
                f"{d['speedup_one_device']:.1f}",
                f"{coarse['N']:.4f} ({coarse['pct_Fo']:.3f} %), {coarse['protocol']}, "
                f"t = {coarse['time_s']} s",
                f"{fine['N']:.4f} ({fine['pct_Fo']:.3f} %)",
            )
        )
    header = (
        "model",
        "SciPy ms/contraction min / median",
        "SciPy contractions/s",
        f"muscle_jax contractions/s (batch {n})",
        "speed-up",
        "speed-up, one device",
        "max abs(dF), dt 0.1 ms: N (% F_o), where",
        f"same, dt {FINE_DT * 1e6:g} µs",
    )
    lines += _table(header, rows)

    if opensim["available"]:
        lines += [
            f"OpenSim {opensim['version']} baseline: {opensim['muscle']}, accuracy "
            f"{opensim['integrator_accuracy']:g}; against {opensim['compared_with']}",
            "",
        ]
        rows = []
        for k in ("bare_integration", "trace_1khz"):
            d = opensim[k]
            per = d["seconds_per_contraction"]
            rows.append(
                _row(
                    k,
                    f"{per['min_s'] * 1e3:.1f} / {per['median_s'] * 1e3:.1f}",
                    f"{d['contractions_per_s']:.1f}",
                    f"{d['speedup']:.1f}",
                    f"{d['speedup_one_device']:.1f}",
                )
            )
        header = (
            "OpenSim run",
            "ms/contraction min / median",
            "contractions/s",
            "speed-up",
            "speed-up, one device",
        )
        lines += _table(header, rows)
    else:
        lines += [f"OpenSim baseline: not run ({opensim['reason']})", ""]

    for key in ("fit", "fit_large"):
        if key not in r:
            continue
        f = r[key]
        lines += [
            f"ED fit of {', '.join(f['free'])} from {f['start']} on {len(f['trials'])} "
            f"trials ({f['samples']} samples); NumPy ED model vs muscle_jax: max "
            f"{f['numpy_ed_vs_jax_max_force_difference_N']:.1e} N",
            "",
        ]
        sp = f["scipy"]
        labels = {
            "jax": "fitting.fit, lm (Levenberg-Marquardt, forward-mode Jacobian)",
            "jax_lbfgs": "fitting.fit, lbfgs (L-BFGS, gradient through the simulator)",
        }
        rows = [
            _row(
                label,
                f"{j['min_s']:.2f} / {j['median_s']:.2f}",
                f"{j['compile_s_per_call']:.2f} (first call {j['first_call']['compile_s']:.2f})",
                f"{j['first_call']['wall_s']:.2f}",
                f"{j['loss_N2']:.10g}",
                f"{j['steps']} steps, final evaluation and uncertainty "
                f"{j['final_evaluation_and_uncertainty_s']:.2f} s",
            )
            for key, label in labels.items()
            for j in [f[key]]
        ]
        rows += [
            _row(
                "least_squares (trf, finite differences), NumPy ED",
                f"{sp['min_s']:.2f} / {sp['median_s']:.2f}",
                "-",
                "-",
                f"{sp['loss_N2']:.10g}",
                f"{sp['model_evaluations']} evaluations",
            ),
        ]
        header = (
            "fit",
            "time after compilation min / median (s)",
            "compile per call (s)",
            "first call wall (s)",
            "loss (N²)",
            "work",
        )
        lines += _table(header, rows)
        lines += [
            f"speed-up, lm: {f['speedup']:.2f} (first call: {f['speedup_first_call']:.2f}); "
            f"lbfgs: {f['speedup_lbfgs']:.2f}",
            "",
        ]
    wp = r["work_precision_run"]
    batch = wp["timing_batch"]
    lines += [
        f"Work-precision on the paper's ramps (benchmarks/work_precision.py, {wp['mode']}): "
        f"largest force error against the same scheme at dt {wp['reference_dt_s']:g} s",
        "",
    ]
    rows = [
        _row(model, scheme, f"{dt:g}", f"{steps:,}", f"{seconds:.4g}", f"{error:.4f}")
        for model, schemes in r["work_precision"].items()
        for scheme, w in schemes.items()
        for dt, steps, seconds, error in zip(
            w["dt_s"],
            w["ce_steps"],
            w[f"seconds_batch_{batch}"],
            w["max_error_pct_Fo"],
            strict=True,
        )
    ]
    header = ("model", "scheme", "dt (s)", "CE steps", f"s, batch {batch}", "max error (% F_o)")
    lines += _table(header, rows)
    lines += [
        f"At the documented accuracy (default scheme: {r['default_scheme']}): CE steps of "
        "backward Euler at 0.1 ms over each scheme's, and forward speed-up over it at batch "
        f"{COMPARE_BATCH}",
        "",
    ]
    rows = [
        _row(model, scheme, "-", "-", "-")
        if at is None
        else _row(
            model,
            scheme,
            f"{at['dt_s']:g}",
            f"{r['steps_ratio_vs_backward_euler'][model][scheme]:.3g}",
            f"{at['speedup']:.3g}",
        )
        for model, schemes in r["schemes_forward_1024"].items()
        for scheme, at in schemes.items()
    ]
    lines += _table(("model", "scheme", "dt (s)", "steps ratio", "forward speed-up"), rows)
    lines += matched_table(r["matched_accuracy"])
    if r["skipped"]:
        lines += ["Skipped: " + "; ".join(r["skipped"]), ""]
    if r["notes"]:
        lines += ["Notes: " + "; ".join(r["notes"]), ""]
    m = r["machine"]
    lines.append(
        f"Machine: {m['platform']}, {m['cpu_count']} CPUs, {m['processor']}, {m['jax_device']}"
    )
    lines.append("Versions: " + ", ".join(f"{k} {v}" for k, v in r["versions"].items() if v))
    return "\n".join(lines)


def matched_table(matched: dict) -> list[str]:
    """Each baseline's tolerances (seconds per contraction, largest error against its own
    reference) and muscle_jax's speed-up at the matched one (``matched.study``)."""
    limit = matched["documented_accuracy_pct_Fo"]
    lines = [
        f"At matched accuracy (benchmarks/matched.py): each baseline at the loosest tolerance "
        f"within {limit:g} % F_o of its own converged solution, against muscle_jax at batch "
        f"{COMPARE_BATCH} with the scheme and step that reach it at least cost",
        "",
    ]
    sides = [(f"LSODA {m}", e) for m, e in matched["scipy"]["models"].items()]
    if matched["opensim"]["available"]:
        sides.append(("OpenSim (1 kHz trace)", matched["opensim"]))
    rows = []
    for name, e in sides:
        for row in e["rows"]:
            chosen = e["matched"] is not None and row["tolerance"] == e["matched"]["tolerance"]
            rows.append(
                _row(
                    name,
                    f"{row['tolerance']:g}" + (" (matched)" if chosen else ""),
                    f"{row['seconds_per_contraction'] * 1e3:.3f}",
                    f"{row['max_error_pct_Fo']:.4f}",
                )
            )
        ours = e["muscle_jax"]
        if ours is not None:
            error = ours.get("max_error_pct_Fo")
            rows.append(
                _row(
                    f"muscle_jax {ours.get('model', name.split()[-1])}",
                    f"{ours['scheme']} at {ours['dt_s']:g} s",
                    f"{ours['seconds_per_contraction'] * 1e3:.4f}",
                    "-" if error is None else f"{error:.4f}",
                )
            )
    header = ("solver", "tolerance", "ms per contraction", "max error (% F_o)")
    lines += _table(header, rows)
    speedups = [
        f"{name}: {e['speedup']:.0f}"
        for name, e in sides[: len(matched["scipy"]["models"])]
        if e["speedup"] is not None
    ]
    opensim = matched["opensim"]
    if opensim["available"] and opensim["speedup"] is not None:
        speedups.append(
            f"OpenSim: {opensim['speedup']['trace_1khz']:.0f} with a 1 kHz trace, "
            f"{opensim['speedup']['bare_integration']:.0f} bare"
        )
    elif not opensim["available"]:
        speedups.append(f"OpenSim not run ({opensim['reason']})")
    lines += ["Speed-up at matched accuracy: " + "; ".join(speedups), ""]
    return lines
