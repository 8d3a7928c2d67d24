"""The sampler engine (executes shared_schemas operations on a ModelBundle) and its front."""

from services.engine.engine import COMPUTE_OPS, SamplerEngine
from services.engine.service import SamplerService, error_envelope

__all__ = ["COMPUTE_OPS", "SamplerEngine", "SamplerService", "error_envelope"]
