"""Writing an imported dataset: the dataset folder with an overview figure of its trials beside
the manifest (:func:`write_import`, :func:`plot_overview`)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from muscle_jax.datasets import Dataset, _swap_in, write_dataset
from muscle_jax.errors import DataImportError
from muscle_jax.files import atomic_open, check_inputs_kept
from muscle_jax.importers.report import ImportReport

#: The file name of the overview figure :func:`write_import` writes into the dataset folder.
OVERVIEW = "overview.png"


def plot_overview(dataset: Dataset, report: ImportReport | None = None):
    """One panel per trial: force (N, left axis) and MTC length (mm, right axis) against time (s),
    the stimulation window shaded, and the samples the onset and end were inferred at marked on
    the trials they were inferred from. Returns a :class:`matplotlib.figure.Figure`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trials = dataset.trials
    cols = min(3, len(trials))
    rows = -(-len(trials) // cols)
    fig = Figure(figsize=(4.6 * cols, 2.9 * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    source = report.source.name if report is not None else dataset.muscle
    fig.suptitle(
        f"{source}: {len(trials)} trials ({dataset.muscle}); force black, MTC length blue; "
        "shaded: stimulation; triangles: the samples it was inferred at"
    )
    lo = min(float(np.min(t.protocol.l_m)) for t in trials)
    hi = max(float(np.max(t.protocol.l_m)) for t in trials)
    pad = max(0.5, 0.05 * (hi - lo))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[len(trials) :]:
        ax.set_visible(False)
    for ax, trial in zip(axes.flat, trials, strict=False):
        t = np.asarray(trial.protocol.time)
        stim = np.asarray(trial.protocol.stimulation)
        on = np.flatnonzero(stim > 0)
        if on.size:
            end = t[on[-1] + 1] if on[-1] + 1 < len(t) else t[-1]
            ax.axvspan(t[on[0]], end, color="C1", alpha=0.15, lw=0)
        ax.plot(t, trial.force, color="k", lw=0.8)
        inferred = report.inferred.get(trial.id) if report is not None else None
        if inferred is not None:
            k = [inferred.on_index, inferred.off_index]
            ax.plot(t[k], np.asarray(trial.force)[k], "v", color="C3", ms=6)
        ax.set_ylabel("force (N)")
        ax.set_xlabel("time (s)")
        length = ax.twinx()
        length.plot(t, np.asarray(trial.protocol.l_m), color="C0", lw=0.8)
        length.set_ylim(lo - pad, hi + pad)
        length.set_ylabel("MTC length (mm)", color="C0")
        ax.set_zorder(length.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax.set_title(f"{trial.id} ({trial.info.get('role')})", fontsize="medium")
    return fig


def write_import(
    dataset: Dataset,
    report: ImportReport,
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
) -> Path:
    """Write an imported dataset to folder ``path`` (:func:`muscle_jax.write_dataset`) with the
    overview figure :data:`OVERVIEW` (:func:`plot_overview`) beside its manifest.

    Both are written into a temporary folder beside ``path`` and renamed into place together, so
    a failure leaves the earlier folder or none. An existing non-empty folder is refused unless
    ``overwrite``. :func:`muscle_jax.load_dataset` reads only the manifest and the trial files it
    lists, so the figure does not disturb it. Returns ``path``.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise DataImportError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DataImportError(f"{out}: folder exists and is not empty (overwrite=True replaces it)")
    check_inputs_kept([], [("the export", report.source)], replaced=out)
    figure = plot_overview(dataset, report)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".import"))
    try:
        folder = write_dataset(dataset, staging / "dataset")
        with atomic_open(folder / OVERVIEW, binary=True) as fh:
            figure.savefig(fh, format="png", dpi=100)
        _swap_in(folder, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out
