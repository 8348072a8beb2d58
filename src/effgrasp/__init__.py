"""effgrasp: physics-aware dexterous grasp generation with flow matching (EFF-Grasp)."""

__version__ = "0.1.0"
__all__ = ["__version__"]
