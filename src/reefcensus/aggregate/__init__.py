"""Aggregation of repeat detections into individuals: DBSCAN, the thesis MHT, an exact
global solver."""

from reefcensus.aggregate.aggregate import AGGREGATORS, AggregationResult, aggregate
from reefcensus.aggregate.motion import (
    RandomWalkModel,
    UniformSpeedModel,
    sigma_from_speed_quantile,
)

__all__ = [
    "AGGREGATORS",
    "AggregationResult",
    "RandomWalkModel",
    "UniformSpeedModel",
    "aggregate",
    "sigma_from_speed_quantile",
]
