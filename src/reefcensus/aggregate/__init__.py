"""Aggregation of repeat detections into individuals: DBSCAN, MHT, exact solver."""
