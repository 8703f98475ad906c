"""hil.emt: EMT study area (Dommel nodal solver, numba kernel, DFIG, boundary interface); see docs/emt.md."""
from .study_area import EXAMPLE_CONFIG, EXAMPLE_CONFIGS, StudyArea

__all__ = ["StudyArea", "EXAMPLE_CONFIG", "EXAMPLE_CONFIGS"]
