"""Simulated benthic reference sites: terrain, AUV lawnmower surveys and simulated VPR descriptors.

Pure simulation (numpy/scipy/numba): no database, no web. See :mod:`.terrain`, :mod:`.survey` and
:mod:`.descriptors` (the descriptors are simulated, not produced by a neural network).
"""

from service.simulation.descriptors import (
    MODELS,
    SimModel,
    describe_corners,
    describe_site,
    describe_visit,
    release_appearance,
)
from service.simulation.survey import (
    PAPER_SITES,
    SimulatedSite,
    SimulatedVisit,
    SurveyDynamics,
    SurveyPlan,
    paper_scale,
    simulate_site,
    sirius_camera,
)
from service.simulation.terrain import SITE_KINDS, Terrain, cast_ranges, make_terrain

__all__ = [
    "MODELS",
    "PAPER_SITES",
    "SITE_KINDS",
    "SimModel",
    "SimulatedSite",
    "SimulatedVisit",
    "SurveyDynamics",
    "SurveyPlan",
    "Terrain",
    "cast_ranges",
    "describe_corners",
    "describe_site",
    "describe_visit",
    "make_terrain",
    "paper_scale",
    "release_appearance",
    "simulate_site",
    "sirius_camera",
]
