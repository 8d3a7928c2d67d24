"""Sampler-service clients for the planner (HTTP and Zenoh, same methods).

Only shared_schemas, numpy, httpx and zenoh are imported here: never torch or services.
"""

from planner_client.clients.errors import SamplerError
from planner_client.clients.http_client import HttpSamplerClient
from planner_client.clients.zenoh_client import ZenohSamplerClient

__all__ = ["HttpSamplerClient", "SamplerError", "ZenohSamplerClient"]
