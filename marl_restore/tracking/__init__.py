"""Tracking layer: the MLflow store (runs, batched metrics, artifacts) and the report read back from it."""

from .store import Tracker, store_lock, tracking_uri

__all__ = ["Tracker", "store_lock", "tracking_uri"]
