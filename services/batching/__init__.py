"""Dynamic batching of compatible requests onto one worker thread."""

from services.batching.batcher import (
    BatcherStopped,
    BatchStats,
    DeadlineExceeded,
    DynamicBatcher,
    Overloaded,
)

__all__ = ["BatchStats", "BatcherStopped", "DeadlineExceeded", "DynamicBatcher", "Overloaded"]
