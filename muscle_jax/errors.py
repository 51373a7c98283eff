"""The exceptions muscle_jax raises for bad input. All derive from :class:`MuscleJaxError`."""


class MuscleJaxError(ValueError):
    """Base class: the input given to muscle_jax is not usable; the message says why and where."""


class ParameterError(MuscleJaxError):
    """A parameter set or parameter file is invalid (unknown or missing names, bad values)."""


class ProtocolError(MuscleJaxError):
    """A protocol (length and stimulation traces, or their builders' options) is invalid."""


class DatasetError(MuscleJaxError):
    """A dataset folder (manifest or trial CSV) is invalid; the message names the file, and the
    row and column where relevant."""


class DataImportError(MuscleJaxError):
    """A lab export, or the mapping that says what its columns are, cannot be imported into a
    dataset (``muscle_jax.importers``), or the stimulation cannot be inferred from its force; the
    message names the file, and the row, column or key where relevant."""


class OutputError(MuscleJaxError):
    """An output folder that a run may not write: another run holds it, or writing it would
    delete or overwrite one of the run's own inputs (:mod:`muscle_jax.files`)."""


class AnalysisError(MuscleJaxError):
    """A recording or trace cannot be analysed (:mod:`muscle_jax.analysis`): mismatched or
    non-finite arrays, too few cycles, cycles out of range, no stimulation to time from."""


class ResourceError(MuscleJaxError):
    """A request would take more CE steps or memory than the limits allow
    (:func:`muscle_jax.budget.check_budget`); the message gives the estimate, the limit and how
    to raise it."""


class SolverError(MuscleJaxError):
    """A simulation's implicit CE step did not solve its force balance (the solver status of a
    trace, :func:`muscle_jax.solver_status`); the message names the contraction, the time and
    the residual."""
