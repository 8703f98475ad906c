"""hil.emt: EMT study area (Dommel nodal solver, numba kernel, DFIG, boundary interface); see docs/emt.md.

StudyArea and the example configs load on first use (PEP 562), so that importing one module of the package (the
shared Cp of hil.emt.aero for hil.control's study plant) does not load the solver and compile-check every kernel."""

__all__ = ["StudyArea", "EXAMPLE_CONFIG", "EXAMPLE_CONFIGS"]


def __getattr__(name: str):
    if name in __all__:
        from . import study_area

        return getattr(study_area, name)
    raise AttributeError(f"module 'hil.emt' has no attribute {name!r}")
