"""PyBullet client creation shared by every part of `sim`."""

from __future__ import annotations

import os
import sys

import pybullet as p
from pybullet_utils import bullet_client


def direct_client() -> bullet_client.BulletClient:
    """A new PyBullet DIRECT client. PyBullet's C code prints "argv[0]=" on stdout when it
    connects, which would corrupt `--json` output; that line goes to stderr instead."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        return bullet_client.BulletClient(connection_mode=p.DIRECT)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
