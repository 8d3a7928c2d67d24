"""HTTP front of the sampler service (FastAPI)."""

from services.http.app import create_app

__all__ = ["create_app"]
