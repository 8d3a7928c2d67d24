"""The Dockerfiles, checked without docker: what they copy exists and reaches the build
context, what they install is what pyproject.toml lists, the images run as a non-root user,
the sampler binds beyond loopback only with a token warning and probes /healthz, and the
commands they run import nothing the image lacks (the planner image has no torch)."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from tests.deploy.deployfiles import (
    DEPLOY,
    DOCKERFILES,
    IMPORT_NAMES,
    PLANNER_DOCKERFILE,
    PYPROJECT,
    REPO,
    SAMPLER_DOCKERFILE,
    app_routes,
    build_context,
    copy_sources,
    dockerfile,
    dockerignore,
    env_of,
    final_stage,
    ignored,
    image_argv,
    parse_dimsam,
    run_text,
    setting_env_names,
    settings_from,
)


def _load_requirements_script() -> ModuleType:
    """deploy/requirements.py, the script the Dockerfiles run (not a package module)."""
    spec = importlib.util.spec_from_file_location("deploy_requirements", DEPLOY / "requirements.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


reqs = _load_requirements_script()

IDS = [p.name for p in DOCKERFILES]
LOCAL_PACKAGES = {
    "shared_schemas",
    "services",
    "planner_client",
    "sim",
    "experiments",
    "dimsam_cli",
}


def extras_installed(path: Path) -> list[str]:
    """The pyproject extras a Dockerfile installs (through deploy/requirements.py)."""
    found = re.findall(r"requirements\.py\s+([a-z][\w-]*)", run_text(dockerfile(path)))
    return sorted(set(found))


def installed_distributions(path: Path) -> set[str]:
    return {reqs.name_of(r) for r in reqs.requirements(extras_installed(path))}


def copied_packages(path: Path) -> set[str]:
    return {s.split("/")[0] for s in copy_sources(dockerfile(path))} & LOCAL_PACKAGES


# --- what is copied and installed ------------------------------------------------------------


@pytest.mark.parametrize("path", DOCKERFILES, ids=IDS)
def test_copy_sources_exist_and_reach_the_build_context(path: Path) -> None:
    context = build_context(path)
    sources = copy_sources(dockerfile(path))
    assert sources
    for src in sources:
        assert (REPO / src).exists(), f"{path.name}: COPY {src}: no such file in the repository"
        under = [f for f in context if f == src or f.startswith(src.rstrip("/") + "/")]
        assert under, f"{path.name}: COPY {src}: excluded by {path.name}.dockerignore"
    # nothing else: no virtualenv, data, tests or caches
    tops = {f.split("/")[0] for f in context}
    assert tops <= {Path(s).parts[0] for s in sources}, tops
    assert not [f for f in context if "__pycache__" in f or f.endswith(".pyc")]


def test_dockerignore_matcher() -> None:
    pats = dockerignore(SAMPLER_DOCKERFILE.with_name("Dockerfile.dockerignore"))
    assert ignored(".venv/bin/python", pats) and ignored("tests/conftest.py", pats)
    assert not ignored("services/config.py", pats)
    assert ignored("services/__pycache__/config.cpython-311.pyc", pats)
    assert not ignored("checkpoints/microwave/diffpush/model.safetensors", pats)
    assert ignored("checkpoints/microwave/diffpush/model.pt", pats)


def test_sampler_image_checkpoints_are_safetensors_and_json() -> None:
    context = build_context(SAMPLER_DOCKERFILE)
    ckpt = [f for f in context if f.startswith("checkpoints/")]
    assert all(f.endswith((".safetensors", ".json", "README.md")) for f in ckpt), ckpt
    tracked = [
        f for f in (REPO / "checkpoints").rglob("*") if f.suffix in (".safetensors", ".json")
    ]
    assert {str(f.relative_to(REPO)) for f in tracked} <= set(ckpt)
    assert any(f.endswith("manifest.json") for f in ckpt)
    assert not [f for f in build_context(PLANNER_DOCKERFILE) if f.startswith("checkpoints/")]


@pytest.mark.parametrize("path", DOCKERFILES, ids=IDS)
def test_installed_extras_exist_in_pyproject(path: Path) -> None:
    extras = extras_installed(path)
    assert extras and set(extras) <= set(PYPROJECT["project"]["optional-dependencies"])
    assert "-e ." in run_text(dockerfile(path))  # the project itself, on the copied source
    # the import-closure tests below block what an image lacks by import name
    for extra in ("sampler", "planner"):
        for r in PYPROJECT["project"]["optional-dependencies"][extra]:
            assert reqs.name_of(r) in IMPORT_NAMES, f"{r}: add its import name to IMPORT_NAMES"


def test_requirements_script() -> None:
    (torch,) = [r for r in PYPROJECT["project"]["optional-dependencies"]["sampler"] if "torch" in r]
    out = subprocess.run(
        [sys.executable, str(REPO / "deploy" / "requirements.py"), "sampler", "--only", "torch"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.split() == [torch] == ["torch==2.13.0"]
    rest = reqs.requirements(["sampler"])
    assert set(PYPROJECT["project"]["dependencies"]) <= set(rest)
    all_ = {reqs.name_of(r) for r in reqs.requirements(["all"])}
    assert {"torch", "pybullet", "pytest"} <= all_
    with pytest.raises(SystemExit):
        reqs.requirements(["no-such-extra"])


def test_sampler_installs_torch_from_the_build_arg_index() -> None:
    text = run_text(dockerfile(SAMPLER_DOCKERFILE))
    assert re.search(r'--index-url "\$TORCH_INDEX_URL" -r /tmp/torch\.txt', text)
    args = [i.args for i in dockerfile(SAMPLER_DOCKERFILE) if i.keyword == "ARG"]
    assert "TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu" in args  # CPU by default
    assert "sampler" in extras_installed(SAMPLER_DOCKERFILE)


def test_planner_image_has_no_torch() -> None:
    assert "torch" not in installed_distributions(PLANNER_DOCKERFILE)
    assert "torch" not in run_text(dockerfile(PLANNER_DOCKERFILE))
    assert extras_installed(PLANNER_DOCKERFILE) == ["planner"]


# --- how the images run ----------------------------------------------------------------------


@pytest.mark.parametrize("path", DOCKERFILES, ids=IDS)
def test_runs_as_a_non_root_user(path: Path) -> None:
    stage = final_stage(dockerfile(path))
    users = [i.args for i in stage if i.keyword == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0")
    (useradd,) = [i.args for i in stage if i.keyword == "RUN" and "useradd" in i.args]
    assert f"--uid {users[-1].split(':')[0]}" in useradd


def test_sampler_binds_all_interfaces_with_a_token_note_and_checks_healthz() -> None:
    instrs = dockerfile(SAMPLER_DOCKERFILE)
    stage = final_stage(instrs)
    env = env_of(stage)
    assert set(env) & {n for n in env if n.startswith("DIMSAM_")} <= setting_env_names()
    s = settings_from({k: v for k, v in env.items() if k.startswith("DIMSAM_")})
    assert s.host == "0.0.0.0"
    (host_env,) = [i for i in stage if i.keyword == "ENV" and "DIMSAM_HOST=" in i.args]
    note = " ".join(host_env.comments)
    assert "DIMSAM_API_TOKEN" in note and "REQUIRED" in note
    exposed = [int(p.split("/")[0]) for i in stage if i.keyword == "EXPOSE" for p in i.args.split()]
    assert exposed == [s.http_port]
    (hc,) = [i for i in stage if i.keyword == "HEALTHCHECK"]
    cmd = hc.json_args()
    assert cmd is not None and cmd[0] == "python"
    path = re.search(r"'http://127\.0\.0\.1:%s(/\w+)'", cmd[-1])
    assert path and path.group(1) == "/healthz" and ("GET", "/healthz") in app_routes()
    assert f"'DIMSAM_HTTP_PORT', '{s.http_port}'" in cmd[-1]
    assert str(s.checkpoints) == "/opt/dimsam/checkpoints"
    assert "checkpoints" in copy_sources(stage)
    assert image_argv(instrs) == ["dimsam", "serve"]


def test_planner_image_runs_the_cli_and_has_no_healthcheck() -> None:
    instrs = dockerfile(PLANNER_DOCKERFILE)
    stage = final_stage(instrs)
    assert [i.args for i in stage if i.keyword == "HEALTHCHECK"] == ["NONE"]
    argv = image_argv(instrs)
    assert argv[:2] == ["dimsam", "plan"]
    parse_dimsam(argv)
    assert "DIMSAM_HOST" not in env_of(stage)


# --- what the commands import ----------------------------------------------------------------

BLOCKER = """
import importlib.abc, json, sys
BLOCKED = set(json.loads(sys.argv[1]))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is not in this image")
sys.meta_path.insert(0, Block())
for m in json.loads(sys.argv[2]):
    __import__(m)
from typer.testing import CliRunner
from dimsam_cli.main import app
for argv in json.loads(sys.argv[3]):
    r = CliRunner().invoke(app, argv)
    assert r.exit_code == 0, (argv, r.output, r.exception)
print(json.dumps(sorted({k.split(".")[0] for k in sys.modules})))
"""


def blocked_imports(path: Path) -> set[str]:
    """Import names the image lacks: packages it does not copy, distributions it skips."""
    all_dists = {reqs.name_of(r) for r in reqs.requirements(["sampler", "planner"])}
    missing = all_dists - installed_distributions(path)
    return (LOCAL_PACKAGES - copied_packages(path)) | {IMPORT_NAMES[d] for d in missing}


def run_blocked(path: Path, modules: list[str], commands: list[list[str]]) -> set[str]:
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            BLOCKER,
            json.dumps(sorted(blocked_imports(path))),
            json.dumps(modules),
            json.dumps(commands),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return set(json.loads(out.stdout.splitlines()[-1]))


def test_sampler_image_has_what_serve_imports() -> None:
    assert blocked_imports(SAMPLER_DOCKERFILE) >= {"planner_client", "sim", "pybullet", "ompl"}
    loaded = run_blocked(
        SAMPLER_DOCKERFILE,
        ["services.server", "services.http.app", "services.zenoh.node", "services.engine.loading"],
        [["serve", "--help"]],
    )
    assert {"torch", "fastapi", "uvicorn", "zenoh"} <= loaded


def test_planner_image_has_what_plan_imports_and_no_torch() -> None:
    assert blocked_imports(PLANNER_DOCKERFILE) >= {"torch", "fastapi", "uvicorn", "safetensors"}
    loaded = run_blocked(
        PLANNER_DOCKERFILE,
        # the microwave plan path (dimsam plan --task ... --service ...) and its clients
        ["experiments.tamp", "dimsam_cli.commands.tamp", "planner_client.clients", "sim.tasks"],
        [["plan", "--list"], ["plan", "--help"]],
    )
    assert "torch" not in loaded and {"pybullet", "zenoh", "planner_client"} <= loaded
