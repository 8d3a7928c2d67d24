"""Print the requirements of dimsam's base dependencies plus extras, one per line.

The images install their dependencies in a layer of their own, before the source is copied,
so that editing code does not reinstall torch. This reads them from pyproject.toml (the one
list of what each extra needs) instead of repeating them in the Dockerfiles:

    python deploy/requirements.py sampler --only torch     # torch==2.13.0
    python deploy/requirements.py sampler --exclude torch  # everything else the service needs
    python deploy/requirements.py planner                  # the planner image: no torch
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def name_of(requirement: str) -> str:
    """The normalised distribution name of a requirement string ("torch==2.13.0" -> "torch")."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    if m is None:
        raise ValueError(f"not a requirement: {requirement!r}")
    return re.sub(r"[-_.]+", "-", m.group(1)).lower()


def requirements(extras: list[str], pyproject: Path = PYPROJECT) -> list[str]:
    """Base dependencies plus those of `extras` (self-references such as dimsam[a,b] expanded)."""
    project = tomllib.loads(pyproject.read_text())["project"]
    optional: dict[str, list[str]] = project.get("optional-dependencies", {})
    own = name_of(project["name"])
    out: list[str] = []

    def add(reqs: list[str]) -> None:
        for r in reqs:
            if name_of(r) == own:
                inner = re.search(r"\[(.*)\]", r)
                for extra in inner.group(1).split(",") if inner else []:
                    add(optional[extra.strip()])
            elif r not in out:
                out.append(r)

    add(project.get("dependencies", []))
    for extra in extras:
        if extra not in optional:
            raise SystemExit(f"unknown extra {extra!r}; pyproject.toml has {sorted(optional)}")
        add(optional[extra])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("extras", nargs="*", help="optional-dependency groups of pyproject.toml")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--only", action="append", default=[], help="keep only these names")
    group.add_argument("--exclude", action="append", default=[], help="drop these names")
    args = p.parse_args(argv)
    only = {name_of(n) for n in args.only}
    exclude = {name_of(n) for n in args.exclude}
    for r in requirements(args.extras):
        n = name_of(r)
        if (only and n not in only) or n in exclude:
            continue
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
