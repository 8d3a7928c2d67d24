"""The Kubernetes manifests, the compose file and the zenoh configs parse, and agree with the
code: ports with ServiceSettings, probe paths with the FastAPI routes, DIMSAM_* variables with
the settings, commands and options with the CLI, the HPA's metric with /metrics."""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

import pytest

from services.config import ServiceSettings
from tests.deploy.deployfiles import (
    DEPLOY,
    K8S,
    KUSTOMIZATIONS,
    REPO,
    SAMPLER_DOCKERFILE,
    CliMismatch,
    app_routes,
    code_env_names,
    connect_endpoints,
    containers,
    default_zenoh_port,
    dockerfile,
    endpoint_port,
    env_of,
    final_stage,
    find,
    image_argv,
    is_dimsam_image,
    k8s_files,
    k8s_objects,
    kubectl,
    kustomize,
    listen_endpoints,
    option_value,
    parse_dimsam,
    pod_spec,
    setting_env_names,
    settings_from,
    yaml_docs,
    zenoh_config,
)

BASE = K8S / "base"
GPU = K8S / "overlays" / "gpu"
EXAMPLES = K8S / "examples"
SECRET_NAME, SECRET_KEY = "dimsam-api-token", "token"
needs_kubectl = pytest.mark.skipif(kubectl() is None, reason="kubectl (kustomize) not installed")


def base_objects() -> list[dict[str, Any]]:
    """The base as kustomize renders it, or its files (the base uses no transformers)."""
    if kubectl() is not None:
        return kustomize(BASE)
    return k8s_objects(sorted(BASE.glob("*.yaml")))


def sampler_container(objs: list[dict[str, Any]]) -> dict[str, Any]:
    (c,) = find(objs, "Deployment", "dimsam-sampler")["spec"]["template"]["spec"]["containers"]
    return c


def container_env(c: dict[str, Any], *, with_image: bool) -> dict[str, str]:
    """The DIMSAM_* environment the process sees: the image's ENV, then the container's
    (secret and field references replaced by plausible values)."""
    env = env_of(final_stage(dockerfile(SAMPLER_DOCKERFILE))) if with_image else {}
    for e in c.get("env", []):
        if "value" in e:
            env[e["name"]] = str(e["value"])
        elif "secretKeyRef" in e.get("valueFrom", {}):
            env[e["name"]] = "secret-from-k8s"
        elif "fieldRef" in e.get("valueFrom", {}):
            env[e["name"]] = "dimsam-sampler-5d9c7f-x2k4q"  # a pod name
    return {k: v for k, v in env.items() if k.startswith("DIMSAM_")}


def named_port(c: dict[str, Any], port: int | str) -> int:
    if isinstance(port, int):
        return port
    (hit,) = [p["containerPort"] for p in c["ports"] if p.get("name") == port]
    return int(hit)


# --- parsing -----------------------------------------------------------------------------


def test_every_manifest_parses() -> None:
    files = k8s_files() + [DEPLOY / "docker-compose.yml"]
    assert len(files) >= 8
    for p in files:
        assert yaml_docs(p), p
    kinds = {o["kind"] for o in k8s_objects()}
    expected = {"Deployment", "Service", "ConfigMap", "HorizontalPodAutoscaler", "Job", "Secret"}
    assert expected <= kinds


def test_kustomizations_list_existing_files() -> None:
    assert {BASE, GPU, K8S / "components" / "hpa-queue-depth"} <= set(KUSTOMIZATIONS)
    for d in KUSTOMIZATIONS:
        (k,) = yaml_docs(d / "kustomization.yaml")
        refs = k.get("resources", []) + k.get("components", [])
        refs += [p["path"] for p in k.get("patches", []) if "path" in p]
        for ref in refs:
            assert (d / ref).exists(), f"{d}: {ref}"


@needs_kubectl
@pytest.mark.parametrize("directory", [BASE, GPU], ids=["base", "gpu"])
def test_kustomize_renders(directory: Path) -> None:
    objs = kustomize(directory)
    assert {o["kind"] for o in objs} >= {"Deployment", "Service", "ConfigMap"}
    for _, c in containers(objs):
        names = [e["name"] for e in c.get("env", [])]
        assert len(names) == len(set(names)), f"duplicate env in {c['name']}: {names}"


def test_zenoh_json5_files_parse() -> None:
    for p in sorted(DEPLOY.glob("*.json5")):
        conf = zenoh_config(p.read_text())
        assert conf["scouting"]["multicast"]["enabled"] is False, p


# --- the zenoh router and the replicas' connection -------------------------------------------


def test_router_configmap_is_deploy_zenoh_router_json5() -> None:
    cm = find(k8s_objects(), "ConfigMap", "zenoh-router-config")
    assert zenoh_config(cm["data"]["router.json5"]) == zenoh_config(
        (DEPLOY / "zenoh-router.json5").read_text()
    )


def test_router_ports_agree() -> None:
    objs = base_objects()
    conf = zenoh_config(find(objs, "ConfigMap", "zenoh-router-config")["data"]["router.json5"])
    assert conf["mode"] == "router"
    port = default_zenoh_port()
    assert [endpoint_port(e) for e in listen_endpoints(conf)] == [port]
    dep = find(objs, "Deployment", "zenoh-router")
    (c,) = pod_spec(dep)["containers"]  # type: ignore[index]
    assert c["image"].startswith("eclipse/zenoh:")
    cfg_path = c["args"][c["args"].index("-c") + 1]
    (mount,) = [m for m in c["volumeMounts"] if cfg_path.startswith(m["mountPath"] + "/")]
    (vol,) = [v for v in pod_spec(dep)["volumes"] if v["name"] == mount["name"]]  # type: ignore[index]
    assert vol["configMap"]["name"] == "zenoh-router-config"
    assert Path(cfg_path).name in find(objs, "ConfigMap", "zenoh-router-config")["data"]
    svc = find(objs, "Service", "zenoh-router")
    (sp,) = svc["spec"]["ports"]
    assert sp["port"] == port and named_port(c, sp["targetPort"]) == port
    assert svc["spec"]["selector"].items() <= dep["spec"]["template"]["metadata"]["labels"].items()


def test_sampler_replicas_are_zenoh_clients_of_the_router_service() -> None:
    objs = base_objects()
    c = sampler_container(objs)
    s = settings_from(container_env(c, with_image=True))
    assert s.zenoh_config is not None
    mount = [m for m in c["volumeMounts"] if str(s.zenoh_config).startswith(m["mountPath"] + "/")]
    spec = find(objs, "Deployment", "dimsam-sampler")["spec"]["template"]["spec"]
    (vol,) = [v for v in spec["volumes"] if v["name"] == mount[0]["name"]]
    cm = find(objs, "ConfigMap", vol["configMap"]["name"])
    conf = zenoh_config(cm["data"][s.zenoh_config.name])
    svc = find(objs, "Service", "zenoh-router")
    assert conf["mode"] == "client"
    assert connect_endpoints(conf) == [
        f"tcp/{svc['metadata']['name']}:{svc['spec']['ports'][0]['port']}"
    ]
    # a client replica listens nowhere (any number share a node); the settings must not
    # override the file's mode or endpoints either
    assert listen_endpoints(conf) == []
    assert not {"zenoh_mode", "zenoh_listen", "zenoh_connect"} & s.model_fields_set


def test_compose_replicas_reach_the_compose_router() -> None:
    (compose,) = yaml_docs(DEPLOY / "docker-compose.yml")
    services = compose["services"]
    image_env = env_of(final_stage(dockerfile(SAMPLER_DOCKERFILE)))
    for name, svc in services.items():
        if svc.get("build", {}).get("dockerfile") != "deploy/Dockerfile":
            continue
        env = {**image_env, **{k: str(v) for k, v in svc["environment"].items()}}
        env["DIMSAM_API_TOKEN"] = "from-the-host"
        s = settings_from(env)
        assert s.host == "0.0.0.0" and s.token
        # the file inside the image is deploy/sampler-zenoh.json5 (COPY in the Dockerfile)
        rel = Path(s.zenoh_config or "").relative_to("/opt/dimsam")
        conf = zenoh_config((REPO / rel).read_text())
        assert conf["mode"] == "client" and listen_endpoints(conf) == []
        (ep,) = connect_endpoints(conf)
        host, port = ep.removeprefix("tcp/").rsplit(":", 1)
        assert host in services and int(port) == default_zenoh_port(), ep
        assert [p.rsplit(":", 1)[1] for p in svc["ports"]] == [str(s.http_port)], name
        assert all(p.startswith("127.0.0.1:") for p in svc["ports"]), "publish on loopback"
    router = services["zenoh-router"]
    assert router["ports"][0].rsplit(":", 1)[1] == str(default_zenoh_port())


# --- the sampler Deployment ------------------------------------------------------------------


def test_sampler_ports_agree_with_settings() -> None:
    objs = base_objects()
    c = sampler_container(objs)
    s = settings_from(container_env(c, with_image=True))
    assert s.http_port == ServiceSettings().http_port  # the documented default, 8765
    (port,) = c["ports"]
    assert port["containerPort"] == s.http_port
    svc = find(objs, "Service", "dimsam-sampler")
    (sp,) = svc["spec"]["ports"]
    assert named_port(c, sp["targetPort"]) == s.http_port
    dep = find(objs, "Deployment", "dimsam-sampler")
    labels = dep["spec"]["template"]["metadata"]["labels"]
    assert svc["spec"]["selector"].items() <= labels.items()
    assert dep["spec"]["selector"]["matchLabels"].items() <= labels.items()
    notes = dep["spec"]["template"]["metadata"]["annotations"]
    assert int(notes["prometheus.io/port"]) == s.http_port
    assert ("GET", notes["prometheus.io/path"]) in app_routes()


def test_probes_are_real_routes() -> None:
    c = sampler_container(base_objects())
    ready, live = c["readinessProbe"]["httpGet"], c["livenessProbe"]["httpGet"]
    assert (ready["path"], live["path"]) == ("/readyz", "/healthz")
    routes = app_routes()
    http_port = settings_from(container_env(c, with_image=True)).http_port
    for probe in (ready, live):
        assert ("GET", probe["path"]) in routes
        assert named_port(c, probe["port"]) == http_port


def test_liveness_answers_while_models_load_and_readiness_does_not() -> None:
    """A liveness probe on a path that waits for the models would restart loading pods."""
    from fastapi.testclient import TestClient

    from services.engine.service import SamplerService
    from services.http.app import create_app

    c = sampler_container(base_objects())
    service = SamplerService(ServiceSettings(random_init=True, zenoh_enabled=False))
    with TestClient(create_app(service)) as client:  # not loaded: no model yet
        assert client.get(c["livenessProbe"]["httpGet"]["path"]).status_code == 200
        assert client.get(c["readinessProbe"]["httpGet"]["path"]).status_code == 503


def test_sampler_settings_are_valid_and_bind_with_a_token() -> None:
    objs = base_objects()
    c = sampler_container(objs)
    s = settings_from(container_env(c, with_image=True))
    assert s.host == "0.0.0.0" and s.token is not None
    assert s.device == "cpu" and s.torch_threads is not None
    assert str(s.checkpoints) == "/opt/dimsam/checkpoints"
    limits, requests = c["resources"]["limits"], c["resources"]["requests"]
    assert "cpu" in requests and "memory" in requests and "memory" in limits
    assert s.torch_threads <= float(limits["cpu"])  # threads = the cores the pod owns
    assert "nvidia.com/gpu" not in limits
    replica = [e for e in c["env"] if e["name"] == "DIMSAM_REPLICA_ID"]
    assert replica[0]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name"  # unique per pod


@needs_kubectl
def test_gpu_overlay() -> None:
    objs = kustomize(GPU)
    c = sampler_container(objs)
    s = settings_from(container_env(c, with_image=True))
    assert s.device == "cuda"
    assert int(c["resources"]["limits"]["nvidia.com/gpu"]) == 1
    assert c["image"].endswith(":cuda")
    hpa = find(objs, "HorizontalPodAutoscaler", "dimsam-sampler")
    assert [m["type"] for m in hpa["spec"]["metrics"]] == ["Pods"]
    base = sampler_container(kustomize(BASE))
    assert base["readinessProbe"] == c["readinessProbe"] and base["ports"] == c["ports"]


def test_hpa_targets_the_sampler_and_its_metrics_exist() -> None:
    from services.engine.metrics import ServiceMetrics

    objs = base_objects()
    hpa = find(objs, "HorizontalPodAutoscaler", "dimsam-sampler")
    ref = hpa["spec"]["scaleTargetRef"]
    find(objs, ref["kind"], ref["name"])
    assert hpa["spec"]["minReplicas"] <= hpa["spec"]["maxReplicas"]
    (cpu,) = hpa["spec"]["metrics"]
    assert cpu["resource"]["name"] == "cpu"  # needs a cpu request on the container
    assert "cpu" in sampler_container(objs)["resources"]["requests"]
    # the queue-depth variant scales on a gauge the service exports
    (comp,) = yaml_docs(K8S / "components" / "hpa-queue-depth" / "kustomization.yaml")
    patch = comp["patches"][0]["patch"]
    names = set(re.findall(r"name:\s*(dimsam_\w+)", patch))
    adapter = K8S / "components" / "hpa-queue-depth" / "prometheus-adapter-rules.yaml"
    names |= set(re.findall(r"(dimsam_\w+)", adapter.read_text()))
    exported = set(re.findall(r"^# TYPE (\w+) gauge", ServiceMetrics().render().decode(), re.M))
    assert names == {"dimsam_queue_depth"} and names <= exported


# --- the token -------------------------------------------------------------------------------


def test_token_comes_from_the_secret_and_never_from_a_command_line() -> None:
    objs = k8s_objects()
    (secret,) = [o for o in objs if o["kind"] == "Secret"]
    assert secret["metadata"]["name"] == SECRET_NAME and SECRET_KEY in secret["stringData"]
    assert secret not in k8s_objects(sorted(BASE.glob("*.yaml")))  # not applied with a dummy
    users = 0
    for _, c in containers(objs):
        argv = c.get("command", []) + c.get("args", [])
        assert not any("token" in a.lower() for a in argv), argv
        for e in c.get("env", []):
            if e["name"] == "DIMSAM_API_TOKEN":
                users += 1
                assert "value" not in e
                assert e["valueFrom"]["secretKeyRef"] == {"name": SECRET_NAME, "key": SECRET_KEY}
    assert users == 2  # the sampler replicas and the planner Job


# --- DIMSAM_* variables and commands ---------------------------------------------------------


def deploy_text_files() -> list[Path]:
    suffixes = {".yaml", ".yml", ".json5", ".md", ".service", ".example", ".dockerignore"}
    return sorted(
        p
        for p in DEPLOY.rglob("*")
        if p.is_file() and (p.suffix in suffixes or "Dockerfile" in p.name)
    )


def test_every_dimsam_variable_in_deploy_is_real() -> None:
    real = setting_env_names() | code_env_names()
    assert "DIMSAM_ASSET_DIR" in code_env_names()  # the scan finds the direct reads
    seen: set[str] = set()
    for p in deploy_text_files():
        for name in re.findall(r"\bDIMSAM_[A-Z0-9_]*[A-Z0-9]\b", p.read_text()):
            seen.add(name)
            assert name in real, f"{p.relative_to(REPO)}: {name} is no setting"
    assert {"DIMSAM_HOST", "DIMSAM_API_TOKEN", "DIMSAM_ZENOH_CONFIG"} <= seen


def test_sampler_variables_are_settings() -> None:
    settings = setting_env_names()
    for o, c in containers(k8s_objects()):
        if "dimsam-sampler" in c.get("image", ""):
            names = {e["name"] for e in c.get("env", [])}
            assert {n for n in names if n.startswith("DIMSAM_")} <= settings, o["metadata"]


def image_commands() -> list[tuple[str, list[str]]]:
    """(where, argv) of every dimsam command the deployment files run."""
    out: list[tuple[str, list[str]]] = []
    for o, c in containers(k8s_objects()):
        if is_dimsam_image(c["image"]):
            out.append(
                (f"k8s {o['kind']}/{o['metadata']['name']}", c["command"] + c.get("args", []))
            )
    (compose,) = yaml_docs(DEPLOY / "docker-compose.yml")
    for name, svc in compose["services"].items():
        if "build" in svc:
            entry = image_argv(dockerfile(REPO / svc["build"]["dockerfile"]))
            if "command" in svc:  # replaces the image's CMD, keeps its ENTRYPOINT
                df = final_stage(dockerfile(REPO / svc["build"]["dockerfile"]))
                (ep,) = [i.json_args() for i in df if i.keyword == "ENTRYPOINT"]
                entry = list(ep or []) + list(svc["command"])
            out.append((f"compose {name}", entry))
    for unit in sorted((DEPLOY / "systemd").glob("*.service")):
        for line in unit.read_text().splitlines():
            if line.startswith("ExecStart="):
                out.append((f"systemd {unit.name}", shlex.split(line.split("=", 1)[1])))
    return out


def test_every_command_and_option_exists_in_the_cli() -> None:
    cmds = image_commands()
    assert {argv[1] for _, argv in cmds} >= {"serve", "plan"}
    for where, argv in cmds:
        parse_dimsam(argv)  # raises on an unknown command, option or value
        assert "--token" not in " ".join(argv), where


def test_planner_commands_reach_the_router() -> None:
    from sim.tasks import TASKS

    objs = k8s_objects()
    router = find(objs, "Service", "zenoh-router")
    (compose,) = yaml_docs(DEPLOY / "docker-compose.yml")
    for where, argv in image_commands():
        if argv[1] != "plan":
            continue
        assert option_value(argv, "--task") in TASKS, where
        service = option_value(argv, "--service") or ""
        host, port = service.removeprefix("zenoh/tcp/").rsplit(":", 1)
        assert service.startswith("zenoh/tcp/") and int(port) == default_zenoh_port(), where
        if where.startswith("k8s"):
            assert host == router["metadata"]["name"], where
        else:
            assert host in compose["services"], where


def test_parse_dimsam_catches_drift() -> None:
    ctx = parse_dimsam(["dimsam", "serve", "--zenoh-config", "x.json5", "--port", "8765"])
    assert ctx.params["port"] == 8765 and str(ctx.params["zenoh_config"]) == "x.json5"
    for bad in (
        ["dimsam", "serve", "--zenoh-conf", "x.json5"],  # a renamed option
        ["dimsam", "serve", "--port", "http"],  # a wrong type
        ["dimsam", "plan", "--replans", "-1"],  # out of range
        ["dimsam", "serve", "extra"],  # a stray argument
        ["dimsam", "plans"],  # no such command
    ):
        with pytest.raises(CliMismatch):
            parse_dimsam(bad)
