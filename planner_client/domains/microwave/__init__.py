"""The paper's microwave domain: Push / Move / Stow / MoveArm over latent states of an object
seen only as point clouds, boxes of known size, and the Panda on its rail.

```python
from planner_client.domains.microwave import MicrowaveProblem, PlannerConfig, plan_task
plan = plan_task(problem, client, PlannerConfig(sampling="conditional", seed=0))
```
"""

from planner_client.domains.microwave.planner import (
    ExecStep,
    MicrowavePlan,
    PlanAction,
    PlannerConfig,
    plan_task,
)
from planner_client.domains.microwave.world import KnownBox, MicrowaveProblem

__all__ = [
    "ExecStep",
    "KnownBox",
    "MicrowavePlan",
    "MicrowaveProblem",
    "PlanAction",
    "PlannerConfig",
    "plan_task",
]
