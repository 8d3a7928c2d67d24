"""TAMP domains built on the generic engine in `planner_client.tamp`."""
