"""Physics energies (ERF, SPF, SRF) in the paper's and DGA's forms, and their weighted sum."""

from .field import SamplerSpaceEnergy, to_canonical_states
from .physics import VARIANTS, EnergyTerms, PhysicsEnergy
from .terms import erf_eff, erf_original, nearest_point_distance, spf_eff, spf_original, srf_eff, srf_original

__all__ = [
    "VARIANTS",
    "EnergyTerms",
    "PhysicsEnergy",
    "SamplerSpaceEnergy",
    "erf_eff",
    "erf_original",
    "nearest_point_distance",
    "spf_eff",
    "spf_original",
    "srf_eff",
    "srf_original",
    "to_canonical_states",
]
