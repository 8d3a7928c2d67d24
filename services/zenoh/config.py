"""Zenoh session configs of the service side (replicas, routers): light to import (no torch),
so `dimsam cluster up` can open a router without loading the models' stack."""

from __future__ import annotations

import json

import zenoh


def zenoh_config(
    mode: str | None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    config_file: str | None = None,
) -> zenoh.Config:
    """Explicit endpoints, multicast scouting off (no surprise peers on shared networks)."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    # None keeps the file's (or zenoh's) value; a list, even empty, is written: an empty
    # listen list means "listen nowhere", not zenoh's default of every interface.
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf
