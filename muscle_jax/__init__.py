"""muscle_jax: a differentiable JAX simulator of muscle–tendon contraction with contraction
history, after Ettema & Meijer's classic Hill (H), modified Hill (MH) and exponential decay (ED)
models.

Importing muscle_jax turns on JAX's 64-bit mode (``jax_enable_x64``): fitting needs float64, and
float32 stays selectable per call (``simulate(..., dtype=jnp.float32)``).
"""

import jax

jax.config.update("jax_enable_x64", True)

from muscle_jax.compilation_cache import enable_compilation_cache  # noqa: E402
from muscle_jax.datasets import (  # noqa: E402
    Dataset,
    Trial,
    load_dataset,
    select_trials,
    subject_muscle,
    write_dataset,
)
from muscle_jax.errors import (  # noqa: E402
    AnalysisError,
    DataImportError,
    DatasetError,
    MuscleJaxError,
    OutputError,
    ParameterError,
    ProtocolError,
    ResourceError,
    SolverError,
)
from muscle_jax.importers.mapping import load_mapping  # noqa: E402
from muscle_jax.importers.wide import import_wide  # noqa: E402
from muscle_jax.importers.write import write_import  # noqa: E402
from muscle_jax.models import MODELS, Model, Params  # noqa: E402
from muscle_jax.params import builtin_names, load_params, save_params  # noqa: E402
from muscle_jax.protocols import (  # noqa: E402
    Protocol,
    Ramp,
    isokinetic,
    isometric,
    isometric_reference,
    make_protocol,
    paper_ramps,
    stack,
    stretch_shortening,
)
from muscle_jax.pulse_protocols import (  # noqa: E402
    PulseTrain,
    WorkLoop,
    WorkLoopSweep,
    tetanus,
    twitch,
    work_loop,
    workloop_sweep,
)
from muscle_jax.sharding import batch_mesh, use_cpu_cores  # noqa: E402
from muscle_jax.simulate import DEFAULT_DT, Trace, simulate  # noqa: E402
from muscle_jax.status import SolverStatus, solver_status  # noqa: E402
from muscle_jax.sweep import SweepRow, isokinetic_sweep, sweep  # noqa: E402

__all__ = [
    "DEFAULT_DT",
    "MODELS",
    "AnalysisError",
    "DataImportError",
    "Dataset",
    "DatasetError",
    "Model",
    "MuscleJaxError",
    "OutputError",
    "ParameterError",
    "Params",
    "Protocol",
    "ProtocolError",
    "PulseTrain",
    "Ramp",
    "ResourceError",
    "SolverError",
    "SolverStatus",
    "SweepRow",
    "Trace",
    "Trial",
    "WorkLoop",
    "WorkLoopSweep",
    "batch_mesh",
    "builtin_names",
    "enable_compilation_cache",
    "import_wide",
    "isokinetic",
    "isokinetic_sweep",
    "isometric",
    "isometric_reference",
    "load_dataset",
    "load_mapping",
    "load_params",
    "make_protocol",
    "paper_ramps",
    "save_params",
    "select_trials",
    "simulate",
    "solver_status",
    "stack",
    "stretch_shortening",
    "subject_muscle",
    "sweep",
    "tetanus",
    "twitch",
    "use_cpu_cores",
    "work_loop",
    "workloop_sweep",
    "write_dataset",
    "write_import",
]
