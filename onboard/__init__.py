"""LunarNav onboard library: crater-based absolute localization (numpy, scipy, pyarrow, opencv only)."""
from onboard.crater_map import CraterMap
from onboard.estimate import Estimate
from onboard.geometry import Pose
from onboard.localizer import Localizer
from onboard.parametric import ParametricLocalizer
from onboard.particle_filter import ParticleFilter

__all__ = ["CraterMap", "Estimate", "Localizer", "ParametricLocalizer", "ParticleFilter", "Pose"]
