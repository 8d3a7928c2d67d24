"""PyBullet's connect-time chatter must not reach stdout (it breaks `--json` output)."""

from __future__ import annotations

import subprocess
import sys


def test_direct_client_keeps_stdout_clean() -> None:
    code = (
        "from sim.client import direct_client\n"
        "c = direct_client(); c2 = direct_client()\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "ok\n"
