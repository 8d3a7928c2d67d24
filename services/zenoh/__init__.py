"""Zenoh front of the sampler service."""

from services.zenoh.node import ZenohNode, zenoh_config

__all__ = ["ZenohNode", "zenoh_config"]
