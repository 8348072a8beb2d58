"""Grasp synthesis: the optimiser that builds effgrasp's own synthetic grasp dataset.

In the spirit of DexGraspNet: hands are initialised around an object with the palm
towards it (:func:`initialize`), a batched energy of contact distance, penetration,
self-penetration, joint limits and force closure is minimised (:func:`optimize`,
:class:`GraspOptimizer`), fingers are squeezed until contact, and a geometric filter
(:func:`geometric_filter`) keeps grasps worth a physics check. See docs/synth.md.
"""

from .filters import approach_directions, geometric_filter, object_in_hand_depth, octant_coverage
from .initialize import OPEN_POSE, initialize, sample_directions
from .objective import GraspEnergy, GraspTerms, GraspWeights, contact_normals, simplex_projection
from .optimize import GraspOptimizer, OptimizeResult, optimize, squeeze
from .regions import FINGERS, HandRegions, hand_regions
from .synthesize import SynthResult, synthesize

__all__ = [
    "FINGERS",
    "OPEN_POSE",
    "GraspEnergy",
    "GraspOptimizer",
    "GraspTerms",
    "GraspWeights",
    "HandRegions",
    "OptimizeResult",
    "SynthResult",
    "approach_directions",
    "contact_normals",
    "geometric_filter",
    "hand_regions",
    "initialize",
    "object_in_hand_depth",
    "octant_coverage",
    "optimize",
    "sample_directions",
    "simplex_projection",
    "squeeze",
    "synthesize",
]
