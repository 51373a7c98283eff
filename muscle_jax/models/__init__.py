"""The three models of Ettema & Meijer, composed from the element laws and history mechanisms."""

from muscle_jax.models.base import Model, Outputs, Params, State
from muscle_jax.models.exponential_decay import EXPONENTIAL_DECAY
from muscle_jax.models.hill import HILL
from muscle_jax.models.modified_hill import MODIFIED_HILL

#: The models by their short names: ``h`` (classic Hill), ``mh`` (modified Hill), ``ed``.
MODELS: dict[str, Model] = {m.name: m for m in (HILL, MODIFIED_HILL, EXPONENTIAL_DECAY)}

__all__ = [
    "EXPONENTIAL_DECAY",
    "HILL",
    "MODELS",
    "MODIFIED_HILL",
    "Model",
    "Outputs",
    "Params",
    "State",
]
