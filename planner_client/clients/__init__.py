"""Sampler-service clients for the planner (HTTP and Zenoh, same methods).

Only shared_schemas, numpy, httpx and zenoh are imported here: never torch or services. The
interface they share (and the in-process client, services.inprocess, shares too) is
shared_schemas.client.SamplerClientBase.
"""

from planner_client.clients.http_client import HttpSamplerClient
from planner_client.clients.zenoh_client import ZenohSamplerClient
from shared_schemas.client import SamplerClientBase, SamplerError

__all__ = ["HttpSamplerClient", "SamplerClientBase", "SamplerError", "ZenohSamplerClient"]
