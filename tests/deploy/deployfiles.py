"""Readers for the deployment files (Dockerfiles, .dockerignore, compose, k8s manifests) and
the code facts they must agree with (settings, routes, CLI), shared by tests/deploy."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import typer
import yaml

from services.config import ENV_PREFIX, ServiceSettings

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
K8S = DEPLOY / "k8s"
KUSTOMIZATIONS = sorted(p.parent for p in K8S.rglob("kustomization.yaml"))
SAMPLER_DOCKERFILE = DEPLOY / "Dockerfile"
PLANNER_DOCKERFILE = DEPLOY / "planner.Dockerfile"
DOCKERFILES = (SAMPLER_DOCKERFILE, PLANNER_DOCKERFILE)
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())

# Import names of the distributions in pyproject's extras (the import-closure tests block the
# ones an image does not install; a new dependency must be named here).
IMPORT_NAMES = {
    "torch": "torch",
    "fastapi": "fastapi",
    "uvicorn": "uvicorn",
    "eclipse-zenoh": "zenoh",
    "safetensors": "safetensors",
    "prometheus-client": "prometheus_client",
    "httpx": "httpx",
    "pybullet": "pybullet",
    "ompl": "ompl",
    "pyperplan": "pyperplan",
    "up-fast-downward": "up_fast_downward",
    "matplotlib": "matplotlib",
    "pillow": "PIL",
}


# --- YAML ------------------------------------------------------------------------------------


def yaml_docs(path: Path) -> list[Any]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def k8s_files() -> list[Path]:
    """Every YAML file under deploy/k8s (kustomizations, patches and values files included)."""
    return sorted(K8S.rglob("*.yaml"))


def patch_files() -> set[Path]:
    out = set()
    for d in KUSTOMIZATIONS:
        for k in yaml_docs(d / "kustomization.yaml"):
            out |= {(d / p["path"]).resolve() for p in k.get("patches", []) if "path" in p}
    return out


def object_files() -> list[Path]:
    """The files holding whole Kubernetes objects (not kustomizations or patches)."""
    skip = patch_files()
    return [p for p in k8s_files() if p.name != "kustomization.yaml" and p.resolve() not in skip]


def k8s_objects(paths: list[Path] | None = None) -> list[dict[str, Any]]:
    """Every Kubernetes object (a mapping with apiVersion and kind) in the given files."""
    out = []
    for p in object_files() if paths is None else paths:
        out += [
            d for d in yaml_docs(p) if isinstance(d, dict) and "kind" in d and "apiVersion" in d
        ]
    return out


def kubectl() -> str | None:
    return shutil.which("kubectl")


def kustomize(directory: Path) -> list[dict[str, Any]]:
    """`kubectl kustomize DIR`: the objects `kubectl apply -k DIR` would send (offline)."""
    exe = kubectl()
    assert exe is not None
    out = subprocess.run(
        [exe, "kustomize", str(directory)], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    return [d for d in yaml.safe_load_all(out.stdout) if d is not None]


def find(objs: list[dict[str, Any]], kind: str, name: str) -> dict[str, Any]:
    hits = [o for o in objs if o["kind"] == kind and o["metadata"]["name"] == name]
    assert len(hits) == 1, f"{kind}/{name}: {len(hits)} found"
    return hits[0]


def pod_spec(obj: dict[str, Any]) -> dict[str, Any] | None:
    if obj["kind"] in ("Deployment", "StatefulSet", "DaemonSet", "Job"):
        return obj["spec"]["template"]["spec"]  # type: ignore[no-any-return]
    if obj["kind"] == "CronJob":
        return obj["spec"]["jobTemplate"]["spec"]["template"]["spec"]  # type: ignore[no-any-return]
    return None


def containers(objs: list[dict[str, Any]]) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    for o in objs:
        spec = pod_spec(o)
        for c in (spec or {}).get("containers", []) + (spec or {}).get("initContainers", []):
            yield o, c


def is_dimsam_image(image: str) -> bool:
    return image.split("/")[-1].split(":")[0] in ("dimsam-sampler", "dimsam-planner")


# --- Dockerfiles -----------------------------------------------------------------------------


@dataclass
class Instruction:
    stage: int
    keyword: str
    args: str
    comments: list[str] = field(default_factory=list)

    def json_args(self) -> list[str] | None:
        """The exec-form (JSON array) arguments, else None."""
        text = self.args
        for flag in ("--interval", "--timeout", "--start-period", "--start-interval", "--retries"):
            text = re.sub(rf"{flag}=\S+\s*", "", text)
        text = text.removeprefix("CMD").strip() if self.keyword == "HEALTHCHECK" else text
        try:
            value = json.loads(text)
        except ValueError:
            return None
        return value if isinstance(value, list) else None


def dockerfile(path: Path) -> list[Instruction]:
    """Instructions with their stage index (0-based; -1 before the first FROM) and the
    comment lines just above them. Continuation lines are joined."""
    out: list[Instruction] = []
    comments: list[str] = []
    stage = -1
    pending = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            if line.startswith("#"):
                comments.append(line.lstrip("# "))
            else:
                comments = []
            continue
        if line.startswith("#"):  # a comment inside a continued instruction
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        text = (pending + line).strip()
        pending = ""
        keyword, _, args = text.partition(" ")
        keyword = keyword.upper()
        if keyword == "FROM":
            stage += 1
        out.append(Instruction(stage, keyword, args.strip(), comments))
        comments = []
    return out


def final_stage(instrs: list[Instruction]) -> list[Instruction]:
    last = max(i.stage for i in instrs)
    return [i for i in instrs if i.stage == last]


def env_of(instrs: list[Instruction]) -> dict[str, str]:
    """ENV key=value pairs, in order (later ones win)."""
    env: dict[str, str] = {}
    for i in instrs:
        if i.keyword == "ENV":
            for part in shlex.split(i.args):
                key, eq, value = part.partition("=")
                assert eq, f"ENV {i.args!r}: use the key=value form"
                env[key] = value
    return env


def copy_sources(instrs: list[Instruction]) -> list[str]:
    """Sources of every COPY / ADD from the build context (not --from=another stage)."""
    out = []
    for i in instrs:
        if i.keyword in ("COPY", "ADD"):
            parts = shlex.split(i.args)
            if any(p.startswith("--from=") for p in parts):
                continue
            parts = [p for p in parts if not p.startswith("--")]
            out += parts[:-1]
    return out


def run_text(instrs: list[Instruction]) -> str:
    return "\n".join(i.args for i in instrs if i.keyword == "RUN")


def image_argv(instrs: list[Instruction]) -> list[str]:
    """ENTRYPOINT + CMD of the final stage, as the container would run them."""
    stage = final_stage(instrs)
    entry = [i for i in stage if i.keyword == "ENTRYPOINT"]
    cmd = [i for i in stage if i.keyword == "CMD"]
    argv: list[str] = []
    for group in (entry, cmd):
        if group:
            value = group[-1].json_args()
            assert value is not None, f"{group[-1].keyword} must use the exec (JSON) form"
            argv += value
    return argv


# --- .dockerignore (BuildKit semantics: last matching pattern wins, parents count) ----------


def _pattern_regex(pattern: str) -> re.Pattern[str]:
    out, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out, i = out + "(?:.*/)?", i + 3
        elif pattern.startswith("**", i):
            out, i = out + ".*", i + 2
        elif pattern[i] == "*":
            out, i = out + "[^/]*", i + 1
        elif pattern[i] == "?":
            out, i = out + "[^/]", i + 1
        else:
            out, i = out + re.escape(pattern[i]), i + 1
    return re.compile(out + r"\Z")


def dockerignore(path: Path) -> list[tuple[bool, re.Pattern[str]]]:
    """(is_exception, regex) per pattern line."""
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        exception = line.startswith("!")
        pattern = line.removeprefix("!").strip().strip("/")
        out.append((exception, _pattern_regex(pattern)))
    return out


def ignored(rel: str, patterns: list[tuple[bool, re.Pattern[str]]]) -> bool:
    parts = rel.split("/")
    candidates = [rel] + ["/".join(parts[: k + 1]) for k in range(len(parts) - 1)]
    matched = False
    for exception, rx in patterns:
        if exception != matched:
            continue
        if any(rx.match(c) for c in candidates):
            matched = not exception
    return matched


def build_context(dockerfile_path: Path) -> list[str]:
    """Tracked files that reach the build context of `dockerfile_path` (repository root)."""
    ignore_file = dockerfile_path.with_name(dockerfile_path.name + ".dockerignore")
    patterns = dockerignore(ignore_file)
    return [f for f in tracked_files() if not ignored(f, patterns)]


@cache
def tracked_files() -> tuple[str, ...]:
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    return tuple(f for f in out.stdout.splitlines() if (REPO / f).is_file())


# --- code facts ------------------------------------------------------------------------------


def setting_env_names() -> set[str]:
    """The DIMSAM_* variables ServiceSettings.from_env reads."""
    return {ENV_PREFIX + name.upper() for name in ServiceSettings.model_fields}


def code_env_names() -> set[str]:
    """DIMSAM_* variables read directly (os.environ / getenv) by the packages."""
    rx = re.compile(r"""(?:environ(?:\.get)?\s*[\[(]|getenv\s*\()\s*["'](DIMSAM_[A-Z0-9_]+)["']""")
    names: set[str] = set()
    for pkg in ("services", "planner_client", "sim", "experiments", "dimsam_cli", "shared_schemas"):
        for p in (REPO / pkg).rglob("*.py"):
            names |= set(rx.findall(p.read_text()))
    return names


def settings_from(env: dict[str, str]) -> ServiceSettings:
    return ServiceSettings.from_env(env)


def default_zenoh_port() -> int:
    """The port of a peer replica's default Zenoh listen endpoint (7447)."""
    s = ServiceSettings(zenoh_mode="peer")
    endpoints = getattr(s, "zenoh_listen_endpoints", None) or s.zenoh_listen
    return endpoint_port(endpoints[0])


def endpoint_port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


@cache
def app_routes() -> frozenset[tuple[str, str]]:
    """(method, path) of every route of the FastAPI app (a service that has not loaded)."""
    from services.engine.service import SamplerService
    from services.http.app import create_app

    app = create_app(SamplerService(ServiceSettings(random_init=True, zenoh_enabled=False)))
    return frozenset((m, r.path) for r in app.routes for m in (getattr(r, "methods", None) or ()))


def zenoh_config(text: str) -> dict[str, Any]:
    """A json5 zenoh config, parsed and completed by zenoh itself."""
    import zenoh

    return json.loads(str(zenoh.Config.from_json5(text)))  # type: ignore[no-any-return]


def listen_endpoints(conf: dict[str, Any]) -> list[str]:
    eps = conf["listen"]["endpoints"]
    return list(eps.get(conf["mode"], [])) if isinstance(eps, dict) else list(eps)


def connect_endpoints(conf: dict[str, Any]) -> list[str]:
    eps = conf["connect"]["endpoints"]
    return list(eps.get(conf["mode"], [])) if isinstance(eps, dict) else list(eps)


# --- CLI -------------------------------------------------------------------------------------


class CliMismatch(Exception):
    """A deployment file runs a command, option or value the CLI does not have."""


def parse_dimsam(argv: list[str]) -> Any:
    """Parse `dimsam ...` as the CLI would (commands, options, types, ranges) without running
    it, and return the command's context. Raises CliMismatch. (typer vendors click, so the
    command tree is walked by duck typing: groups have `.commands`.)"""
    from typer.exceptions import TyperException

    from dimsam_cli.main import app

    if Path(argv[0]).name != "dimsam":
        raise CliMismatch(f"not a dimsam command: {argv}")
    cmd: Any = typer.main.get_command(app)
    args = list(argv[1:])
    path = ["dimsam"]
    while getattr(cmd, "commands", None) and args and args[0] in cmd.commands:
        path.append(args.pop(0))
        cmd = cmd.commands[path[-1]]
    try:
        ctx = cmd.make_context(" ".join(path), args)
    except TyperException as e:
        raise CliMismatch(f"{' '.join(path)} {args}: {e}") from e
    except Exception as e:  # `--help` exits (code 0) during parsing
        if type(e).__name__ == "Exit" and getattr(e, "exit_code", None) == 0:
            return None
        raise
    leftover = list(getattr(ctx, "_protected_args", [])) + list(ctx.args)
    if leftover:
        raise CliMismatch(f"{' '.join(path)}: no command or argument {leftover}")
    return ctx


def option_value(argv: list[str], option: str) -> str | None:
    for k, a in enumerate(argv):
        if a == option and k + 1 < len(argv):
            return argv[k + 1]
        if a.startswith(option + "="):
            return a.split("=", 1)[1]
    return None
