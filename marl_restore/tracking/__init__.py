"""Tracking layer: the MLflow store (runs, batched metrics, artifacts) and the report read back from it."""

from .store import Tracker, check_store, store_calls, store_lock, tracking_uri

__all__ = ["Tracker", "check_store", "store_calls", "store_lock", "tracking_uri"]
