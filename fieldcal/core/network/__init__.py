"""Network adjustment of tracker stations and points in one least-squares solution
(docs/network.md): model, datum, sparse Schur solver, statistics and data snooping.

Pure core: numpy, the standard library and fieldcal.errors only (plus the best-fit code of fieldcal.core).
"""

from fieldcal.core.network.adjust import Adjustment, adjust
from fieldcal.core.network.model import KINDS, LEVEL_OBSERVED, LEVELLED, SIX_DOF, StationSpec
from fieldcal.core.network.problem import Datum, Distances, Network, Options, Shots

__all__ = ["Adjustment", "adjust", "Datum", "Distances", "Network", "Options", "Shots", "StationSpec",
           "KINDS", "SIX_DOF", "LEVELLED", "LEVEL_OBSERVED"]
