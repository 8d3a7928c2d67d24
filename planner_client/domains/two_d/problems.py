"""Named 2D problems (JSON files in ``problems/``) turned into PDDL problems + TAMP problems."""

from __future__ import annotations

from pathlib import Path

from planner_client.domains.two_d.world import World
from planner_client.tamp import TampProblem

HERE = Path(__file__).parent
DOMAIN_FILE = HERE / "domain.pddl"
PROBLEM_DIR = HERE / "problems"


def problem_names() -> list[str]:
    return sorted(p.stem for p in PROBLEM_DIR.glob("*.json"))


def load_world(name_or_path: str | Path) -> World:
    p = Path(name_or_path)
    if p.suffix == ".json" and p.exists():
        return World.load(p)
    named = PROBLEM_DIR / f"{name_or_path}.json"
    if named.exists():
        return World.load(named)
    raise FileNotFoundError(
        f"no 2D problem {str(name_or_path)!r}; named problems: {', '.join(problem_names())}"
    )


def init_pose_name(b: str) -> str:
    return f"{b}-p0"


def pddl_problem(world: World) -> str:
    """The PDDL problem text (initial continuous values are objects named here)."""
    objs = sorted(world.blocks) + sorted(world.regions)
    init = ["(handempty)", "(canmove)", "(conf q0)", "(atconf q0)"]
    for b in sorted(world.blocks):
        p = init_pose_name(b)
        objs.append(p)
        init += [f"(block {b})", f"(pose {b} {p})", f"(atpose {b} {p})"]
        # containment of initial poses is decided here; sampled poses get it from sample-pose
        x = world.init_poses[b]
        init += [
            f"(contained {b} {p} {r})" for r in sorted(world.regions) if world.contained(b, x, r)
        ]
    init += [f"(region {r})" for r in sorted(world.regions)]
    objs.append("q0")
    lines = [
        f"(define (problem {world.name})",
        "  (:domain pick-place-2d)",
        f"  (:objects {' '.join(objs)})",
        "  (:init " + " ".join(init) + ")",
        f"  (:goal {world.goal}))",
    ]
    return "\n".join(lines)


def make_problem(world: World) -> TampProblem:
    values: dict[str, object] = {"q0": tuple(world.init_conf)}
    values.update(world.blocks)
    values.update(world.regions)
    for b, x in world.init_poses.items():
        values[init_pose_name(b)] = x
    return TampProblem.from_pddl(DOMAIN_FILE.read_text(), pddl_problem(world), values)
