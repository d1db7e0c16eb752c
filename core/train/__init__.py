"""Training: the one loop (`fit`), per-method steps and training batches."""

from core.train.loop import FitResult, fit, make_schedule

__all__ = ["FitResult", "fit", "make_schedule"]
