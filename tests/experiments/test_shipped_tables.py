"""The committed checkpoint still does its job: a few fixed Table I / Table II episodes on
held-out assets, with bounds that random or broken weights fail (random weights of the same
architecture measure 0.46 rad, fully_closed 0 % and fully_open 10 % on these episodes).

Short versions of the headline protocol (8 candidates, open loop) keep this in the fast
suite; the full tables are `dimsam eval bidirectional|guided` (docs/RESULTS.md)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("pybullet")

from experiments import table1_bidirectional, table2_guided  # noqa: E402
from planner_client.samplers import HEADLINE, overridden  # noqa: E402
from services.inprocess import InProcessSamplerClient  # noqa: E402
from services.models.bundle import default_repo_checkpoint  # noqa: E402

PROTOCOL = HEADLINE.model_copy(
    update={
        "bidirectional": overridden(HEADLINE.bidirectional, candidates=8, retries=0),
        "guided": overridden(HEADLINE.guided, retries=0),
    }
)


@pytest.fixture(scope="module")
def client() -> InProcessSamplerClient:
    if not (default_repo_checkpoint() / "manifest.json").is_file():
        pytest.skip("no committed checkpoint")
    torch.set_num_threads(1)
    return InProcessSamplerClient.from_pretrained()


def test_table1_on_fixed_episodes(client: InProcessSamplerClient) -> None:
    cfg = table1_bidirectional.Table1Config(
        episodes=8, seed=0, protocol=PROTOCOL, methods=("diffusion",)
    )
    res = table1_bidirectional.run(client, cfg)
    err = res["results"]["diffusion"]["mean_error"]
    # 8 candidates measure 0.065 rad on 100 episodes; the scripted pusher fed the true
    # state 0.016, the paper 0.094
    assert err < 0.08, f"Table I mean error {err:.3f} rad on 8 fixed episodes"
    assert res["target_reading_error"] < 0.06


@pytest.mark.parametrize("goal", ["fully_closed", "fully_open"])
def test_table2_on_fixed_episodes(client: InProcessSamplerClient, goal: str) -> None:
    cfg = table2_guided.Table2Config(goal=goal, episodes=10, seed=0, protocol=PROTOCOL)
    res = table2_guided.run(client, cfg)
    rate = res["success_rate"]
    # 96-99 % on 100 episodes; the paper 94 / 92 %
    assert rate >= 0.8, f"Table II {goal} {rate:.0%} on 10 fixed episodes"
