"""services.cluster: what a LocalCluster starts (the running cluster is exercised by
tests/planner_client/clients/test_zenoh_failover.py and tests/dimsam_cli/test_cluster.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.cluster import ClusterConfig, LocalCluster


def test_replicas_are_client_mode_with_distinct_ids_and_ports() -> None:
    c = LocalCluster(ClusterConfig(replicas=3, http=True, serve_args=("--random-init",)))
    cmds = [c._command(r) for r in c.replicas]
    ids = [cmd[cmd.index("--replica-id") + 1] for cmd in cmds]
    assert ids == ["replica-0", "replica-1", "replica-2"]
    ports = [cmd[cmd.index("--port") + 1] for cmd in cmds]
    assert len(set(ports)) == 3
    for cmd in cmds:
        assert cmd[cmd.index("--zenoh-mode") + 1] == "client"
        assert cmd[cmd.index("--zenoh-connect") + 1] == c.endpoint
        # no listen endpoint: client mode listens nowhere, so replicas share a host
        assert "--zenoh-listen" not in cmd and cmd[-1] == "--random-init"
    no_http = LocalCluster(ClusterConfig(replicas=1))
    assert "--no-http" in no_http._command(no_http.replicas[0])


def test_config_is_checked() -> None:
    with pytest.raises(ValueError):
        ClusterConfig(replicas=0)
    with pytest.raises(ValueError):
        ClusterConfig(router=False)  # joining a router needs its address
    c = LocalCluster(ClusterConfig(router=False, connect="tcp/10.0.0.5:7447"))
    assert c.endpoint == "tcp/10.0.0.5:7447" and c.describe()["router"] is None


def test_importing_it_loads_no_torch() -> None:
    code = "import sys, services.cluster; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
