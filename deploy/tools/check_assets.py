#!/usr/bin/env python3
"""Checks of deploy/ for deploy/check.sh (run with target/deploy-venv's Python: PyYAML,
kubernetes-validate). Each subcommand exits non-zero with a message naming the file on failure.

  static SERVE_HELP HEALTH_HELP   cross-file checks (no network, no processes)
  k8s-validate                    every manifest in deploy/k8s against the Kubernetes schemas
  crd-json                        the custom resources as JSON, for tools/validate-crds.mjs
  image-shell DOCKERFILE PREFIX   the image's ENV / ENTRYPOINT / CMD / HEALTHCHECK as bash arrays,
                                  /opt/panodepth rewritten to PREFIX (check.sh runs that layout)
  k8s-env MANIFEST                the container env of a Deployment as a bash array
  prom-rules URL                  every rule loaded by the Prometheus at URL evaluates without error
  prom-dashboard URL INTERVAL     every dashboard query evaluates there; the core panels have data
"""

import glob
import json
import os
import re
import shlex
import sys
import urllib.parse
import urllib.request

import yaml

DEPLOY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROOT = os.path.dirname(DEPLOY)
K8S_VERSIONS = ["1.31.0", "1.37.0"]  # oldest supported (unhealthyPodEvictionPolicy GA) and newest schema
CRD_KINDS = {("monitoring.coreos.com/v1", "PodMonitor"), ("monitoring.coreos.com/v1", "PrometheusRule")}
GRPC_PORT, METRICS_PORT = 50051, 9090
SERVICE_NAME = "panodepth.v1.DepthEstimation"
# Dashboard panels that must return series once the service has answered a few Estimate calls.
CORE_PANELS = [
    "Execution provider in use", "Instances up", "Requests / s", "Model served",
    "Request rate by method and code", "Request duration by method (p50, p99)",
    "Stage latency p50", "Stage latency p99", "Requests in flight (computing + queued)",
    "Queue wait for a worker (p50, p99)", "Batch size (requests per network call)",
    "SGM valid fraction (p10, median)", "Network calls / s by provider",
]

errors = []


def fail(msg):
    errors.append(msg)


def rel(path):
    return os.path.relpath(path, ROOT)


def load_all(path):
    with open(path) as f:
        return [d for d in yaml.safe_load_all(f) if d]


def k8s_files():
    return sorted(glob.glob(os.path.join(DEPLOY, "k8s", "**", "*.yaml"), recursive=True))


def finish(what):
    if errors:
        for e in errors:
            print(f"FAIL {e}", file=sys.stderr)
        sys.exit(1)
    print(f"ok   {what}")


# ------------------------------------------------------------------------------------------------
# Dockerfiles


def dockerfile_final_stage(path):
    """Instructions (name, rest) of the last stage, continuation lines joined, comments dropped."""
    lines, cur = [], ""
    for raw in open(path):
        line = raw.rstrip("\n")
        if line.lstrip().startswith("#"):
            continue
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        cur += line
        if cur.strip():
            lines.append(cur.strip())
        cur = ""
    stage = []
    for line in lines:
        name, _, rest = line.partition(" ")
        if name.upper() == "FROM":
            stage = []
        stage.append((name.upper(), rest.strip()))
    return stage


def dockerfile_env(stage):
    env = {}
    for name, rest in stage:
        if name == "ENV":
            for tok in shlex.split(rest):
                k, _, v = tok.partition("=")
                env[k] = v
    return env


def exec_form(rest):
    try:
        value = json.loads(rest)
    except json.JSONDecodeError:
        return None
    return value if isinstance(value, list) else None


def check_dockerfile(path, serve_env, health_env):
    stage = dockerfile_final_stage(path)
    names = [n for n, _ in stage]
    env = dockerfile_env(stage)
    where = rel(path)
    user = [r for n, r in stage if n == "USER"]
    if not user or user[-1].split(":")[0] in ("root", "0"):
        fail(f"{where}: the runtime stage must end as a non-root USER (got {user})")
    exposed = {r for n, rest in stage if n == "EXPOSE" for r in rest.split()}
    for port in (f"{GRPC_PORT}/tcp", f"{METRICS_PORT}/tcp"):
        if port not in exposed:
            fail(f"{where}: EXPOSE {port} missing (got {sorted(exposed)})")
    hc = [r for n, r in stage if n == "HEALTHCHECK"]
    if not hc or "CMD" not in hc[-1]:
        fail(f"{where}: no HEALTHCHECK CMD")
    else:
        cmd = exec_form(hc[-1].split("CMD", 1)[1].strip())
        if not cmd or not cmd[0].endswith("/panodepth") or cmd[1:2] != ["health"]:
            fail(f"{where}: HEALTHCHECK must run `panodepth health` in exec form (got {hc[-1]})")
    for n in ("ENTRYPOINT", "CMD", "STOPSIGNAL"):
        if n not in names:
            fail(f"{where}: no {n}")
    if env.get("PANODEPTH_LISTEN") != f"0.0.0.0:{GRPC_PORT}" or env.get("PANODEPTH_METRICS_LISTEN") != f"0.0.0.0:{METRICS_PORT}":
        fail(f"{where}: PANODEPTH_LISTEN / PANODEPTH_METRICS_LISTEN must be 0.0.0.0:{GRPC_PORT} / 0.0.0.0:{METRICS_PORT}")
    if env.get("PANODEPTH_SERVER", "").rsplit(":", 1)[-1] != str(GRPC_PORT):
        fail(f"{where}: PANODEPTH_SERVER (used by the HEALTHCHECK) must point at port {GRPC_PORT}")
    if not env.get("ORT_DYLIB_PATH", "").startswith("/opt/panodepth/lib/"):
        fail(f"{where}: ORT_DYLIB_PATH must name the library copied to /opt/panodepth/lib/")
    if "/opt/panodepth/models/" not in env.get("PANODEPTH_MODEL", ""):
        fail(f"{where}: PANODEPTH_MODEL must name the model copied to /opt/panodepth/models/")
    for k in env:
        if k.startswith("PANODEPTH_") and k not in serve_env | health_env:
            fail(f"{where}: ENV {k} is not a variable of `panodepth serve` or `panodepth health`")
    text = open(path).read()
    if "--release" not in text or "--locked" not in text:
        fail(f"{where}: the build stage must run a --release --locked cargo build")
    if not os.path.exists(path + ".dockerignore"):
        fail(f"{where}: {rel(path)}.dockerignore missing (the context would carry target/)")


# ------------------------------------------------------------------------------------------------
# Kubernetes


def container_env(container):
    return {e["name"]: e.get("value") for e in container.get("env", [])}


def check_deployment(path, doc, serve_env):
    where = f"{rel(path)} Deployment/{doc['metadata']['name']}"
    pod = doc["spec"]["template"]["spec"]
    labels = doc["spec"]["template"]["metadata"]["labels"]
    for k, v in doc["spec"]["selector"]["matchLabels"].items():
        if labels.get(k) != v:
            fail(f"{where}: selector {k}={v} does not match the pod template labels")
    sc = pod.get("securityContext", {})
    if not sc.get("runAsNonRoot"):
        fail(f"{where}: securityContext.runAsNonRoot must be true")
    (c,) = [c for c in pod["containers"] if c["name"] == "panodepth"]
    ports = {p["name"]: p["containerPort"] for p in c.get("ports", [])}
    if ports != {"grpc": GRPC_PORT, "metrics": METRICS_PORT}:
        fail(f"{where}: container ports must be grpc {GRPC_PORT} and metrics {METRICS_PORT} (the image's), got {ports}")
    env = container_env(c)
    for k in env:
        if k.startswith("PANODEPTH_") and k not in serve_env:
            fail(f"{where}: env {k} is not a variable of `panodepth serve`")
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        p = c.get(probe)
        if not p or "grpc" not in p or p["grpc"].get("port") != GRPC_PORT:
            fail(f"{where}: {probe} must be a gRPC health probe on port {GRPC_PORT}")
        elif p["grpc"].get("service", "") not in ("", SERVICE_NAME):
            fail(f"{where}: {probe} asks for service {p['grpc'].get('service')!r}; the server reports '' and {SERVICE_NAME}")
    drain = float(env.get("PANODEPTH_DRAIN_TIMEOUT_S", 30))
    pre = c.get("lifecycle", {}).get("preStop", {})
    pre_s = 0.0
    if "exec" in pre and pre["exec"]["command"][:1] == ["sleep"]:
        pre_s = float(pre["exec"]["command"][1])
    elif "sleep" in pre:
        pre_s = float(pre["sleep"]["seconds"])
    grace = pod.get("terminationGracePeriodSeconds", 30)
    if grace < pre_s + drain + 5:
        fail(f"{where}: terminationGracePeriodSeconds {grace} < preStop {pre_s} + drain {drain} + 5 s margin")
    live = c.get("livenessProbe", {})
    if live.get("periodSeconds", 10) * live.get("failureThreshold", 3) <= drain:
        fail(f"{where}: liveness would kill a draining pod (period x failureThreshold <= drain {drain} s)")
    res = c.get("resources", {})
    if "cpu" not in res.get("requests", {}) or "memory" not in res.get("limits", {}):
        fail(f"{where}: resources need a CPU request and a memory limit")
    return doc["spec"]["selector"]["matchLabels"], c


def check_k8s_cross(serve_env):
    docs = [(p, d) for p in k8s_files() for d in load_all(p)]
    by_kind = {}
    for p, d in docs:
        by_kind.setdefault(d["kind"], []).append((p, d))
    deployments = {}
    for p, d in by_kind.get("Deployment", []):
        deployments[d["metadata"]["name"]] = check_deployment(p, d, serve_env) + (p,)
    for kind in ("Service", "HorizontalPodAutoscaler", "PodDisruptionBudget"):
        names = [d["metadata"]["name"] for _, d in by_kind.get(kind, [])]
        for dep in deployments:
            if dep not in names:
                fail(f"deploy/k8s: no {kind} named {dep} for Deployment {dep}")
    for p, d in by_kind.get("Service", []):
        where = f"{rel(p)} Service/{d['metadata']['name']}"
        sel = d["spec"]["selector"]
        dep = deployments.get(d["metadata"]["name"])
        if dep and sel != dep[0]:
            fail(f"{where}: selector {sel} differs from its Deployment's {dep[0]}")
        if d["spec"].get("clusterIP") != "None":
            fail(f"{where}: must be headless (clusterIP: None) for per-call gRPC balancing")
        for port in d["spec"]["ports"]:
            if port["targetPort"] not in ("grpc", "metrics"):
                fail(f"{where}: targetPort {port['targetPort']} is not a named container port")
    for p, d in by_kind.get("HorizontalPodAutoscaler", []):
        ref = d["spec"]["scaleTargetRef"]
        if ref["kind"] != "Deployment" or ref["name"] not in deployments:
            fail(f"{rel(p)} HPA/{d['metadata']['name']}: scaleTargetRef {ref} names no Deployment here")
    for p, d in by_kind.get("PodDisruptionBudget", []):
        dep = deployments.get(d["metadata"]["name"])
        if dep and d["spec"]["selector"]["matchLabels"] != dep[0]:
            fail(f"{rel(p)} PDB/{d['metadata']['name']}: selector differs from its Deployment's")
    gpu = [c for _, c, _ in deployments.values() if "nvidia.com/gpu" in c.get("resources", {}).get("limits", {})]
    if not gpu:
        fail("deploy/k8s: no Deployment asks for nvidia.com/gpu (the GPU variant)")
    for c in gpu:
        if container_env(c).get("PANODEPTH_DEVICE") not in ("cuda", "auto"):
            fail("deploy/k8s: the GPU Deployment must run with PANODEPTH_DEVICE cuda (or auto)")
    for p, d in by_kind.get("PodMonitor", []):
        sel = d["spec"]["selector"]["matchLabels"]
        for dep, (dsel, _, _) in deployments.items():
            if any(dsel.get(k) != v for k, v in sel.items()):
                fail(f"{rel(p)}: PodMonitor selector {sel} does not select Deployment {dep}'s pods")
        ports = [e.get("port") for e in d["spec"]["podMetricsEndpoints"]]
        if ports != ["metrics"]:
            fail(f"{rel(p)}: PodMonitor must scrape the container port named metrics")
        if d["spec"].get("jobLabel") != "app.kubernetes.io/name":
            fail(f"{rel(p)}: jobLabel must give job=panodepth (the alerts select job=\"panodepth\")")
    rules_file = yaml.safe_load(open(os.path.join(DEPLOY, "prometheus", "rules", "panodepth.yml")))
    prs = by_kind.get("PrometheusRule", [])
    if len(prs) != 1:
        fail(f"deploy/k8s: expected one PrometheusRule, found {len(prs)}")
    elif prs[0][1]["spec"] != rules_file:
        fail(f"{rel(prs[0][0])}: spec differs from deploy/prometheus/rules/panodepth.yml (copy the groups over)")
    if "Namespace" in by_kind:
        fail("deploy/k8s: do not create a Namespace (kubectl apply -n picks it)")


def k8s_validate():
    import kubernetes_validate as kv

    n = 0
    for path in k8s_files():
        for doc in load_all(path):
            key = (doc.get("apiVersion"), doc.get("kind"))
            name = f"{rel(path)} {doc.get('kind')}/{doc.get('metadata', {}).get('name')}"
            if key in CRD_KINDS:
                continue  # tools/validate-crds.mjs
            for version in K8S_VERSIONS:
                try:
                    kv.validate(doc, version, strict=True)
                    n += 1
                except kv.ValidationError as e:
                    path_s = ".".join(str(x) for x in e.path)
                    fail(f"{name}: not valid against Kubernetes {version} (strict): {path_s}: {e.message}")
                except kv.SchemaNotFoundError:
                    fail(f"{name}: kubernetes-validate has no schema for {key} in {version}")
    finish(f"kubernetes-validate --strict: {n} resource validations ({', '.join(K8S_VERSIONS)})")


def crd_json():
    out = []
    for path in k8s_files():
        for doc in load_all(path):
            if (doc.get("apiVersion"), doc.get("kind")) in CRD_KINDS:
                out.append({"file": rel(path), "resource": doc})
    if not out:
        fail("deploy/k8s: no PodMonitor/PrometheusRule found")
        finish("")
    json.dump(out, sys.stdout)


# ------------------------------------------------------------------------------------------------
# compose, Prometheus, Grafana


def check_compose(image_env):
    path = os.path.join(DEPLOY, "compose.yaml")
    c = yaml.safe_load(open(path))
    svc = c["services"]
    for name in ("panodepth", "prometheus", "grafana"):
        if name not in svc:
            fail(f"deploy/compose.yaml: service {name} missing")
    for name, s in svc.items():
        for v in s.get("volumes", []):
            src = v.split(":")[0]
            if src.startswith("."):
                if not os.path.exists(os.path.join(DEPLOY, src)):
                    fail(f"deploy/compose.yaml: {name} mounts {src}, which does not exist")
        b = s.get("build")
        if b and not os.path.isfile(os.path.join(DEPLOY, b["context"], b["dockerfile"])):
            fail(f"deploy/compose.yaml: {name} builds {b['dockerfile']}, which does not exist")
    pd = svc.get("panodepth", {})
    if not any(str(p).endswith(f":{GRPC_PORT}") for p in pd.get("ports", [])):
        fail(f"deploy/compose.yaml: panodepth must publish the gRPC port {GRPC_PORT}")
    grace = str(pd.get("stop_grace_period", "10s")).rstrip("s")
    drain = float(pd.get("environment", {}).get("PANODEPTH_DRAIN_TIMEOUT_S", 30))
    if float(grace) < drain + 5:
        fail(f"deploy/compose.yaml: stop_grace_period {grace}s < drain {drain}s + 5 s")
    prom = yaml.safe_load(open(os.path.join(DEPLOY, "prometheus", "prometheus.yml")))
    targets = [t for j in prom["scrape_configs"] if j["job_name"] == "panodepth" for sc in j["static_configs"] for t in sc["targets"]]
    port = image_env["PANODEPTH_METRICS_LISTEN"].rsplit(":", 1)[1]
    if targets != [f"panodepth:{port}"]:
        fail(f"deploy/prometheus/prometheus.yml: job panodepth must scrape panodepth:{port} (the image's metrics port), got {targets}")
    ds = yaml.safe_load(open(os.path.join(DEPLOY, "grafana", "provisioning", "datasources", "prometheus.yml")))
    urls = [d["url"] for d in ds["datasources"]]
    if urls != ["http://prometheus:9090"]:
        fail(f"deploy/grafana/provisioning/datasources/prometheus.yml: url must be the compose Prometheus, got {urls}")
    prov = yaml.safe_load(open(os.path.join(DEPLOY, "grafana", "provisioning", "dashboards", "panodepth.yml")))
    dash_dir = prov["providers"][0]["options"]["path"]
    mounted = [v for v in svc["grafana"]["volumes"] if v.split(":")[1:2] == [dash_dir]]
    if not mounted:
        fail(f"deploy/compose.yaml: grafana does not mount the dashboards at {dash_dir} (the provider's path)")
    home = svc["grafana"].get("environment", {}).get("GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH", "")
    if not home.startswith(dash_dir + "/") or not os.path.isfile(os.path.join(DEPLOY, "grafana", "dashboards", os.path.basename(home))):
        fail(f"deploy/compose.yaml: GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH {home} is not a provisioned dashboard")


def dashboard_queries():
    """(panel title, expr) for every target and the PromQL inside label_values() of variables."""
    d = json.load(open(os.path.join(DEPLOY, "grafana", "dashboards", "panodepth.json")))
    out = []

    def walk(panels):
        for p in panels:
            for t in p.get("targets", []):
                if t.get("expr"):
                    out.append((p["title"], t["expr"]))
            walk(p.get("panels", []))

    walk(d["panels"])
    for v in d.get("templating", {}).get("list", []):
        q = v.get("query")
        q = q.get("query") if isinstance(q, dict) else q
        m = re.fullmatch(r"label_values\((.*),\s*\w+\)", q or "")
        if m:
            out.append((f"variable {v['name']}", m.group(1)))
    return out


def static(serve_help, health_help):
    serve_env = set(re.findall(r"\[env: (PANODEPTH_[A-Z_]+)=", open(serve_help).read()))
    health_env = set(re.findall(r"\[env: (PANODEPTH_[A-Z_]+)=", open(health_help).read()))
    if len(serve_env) < 10 or "PANODEPTH_SERVER" not in health_env:
        fail(f"could not read the PANODEPTH_* variables from `panodepth serve --help` ({len(serve_env)} found)")
    for df in ("Dockerfile", "Dockerfile.cuda"):
        check_dockerfile(os.path.join(DEPLOY, df), serve_env, health_env)
    image_env = dockerfile_env(dockerfile_final_stage(os.path.join(DEPLOY, "Dockerfile")))
    for f in ("compose.yaml", "compose.cuda.yaml"):
        for s in yaml.safe_load(open(os.path.join(DEPLOY, f)))["services"].values():
            for k in s.get("environment", {}):
                if k.startswith("PANODEPTH_") and k not in serve_env:
                    fail(f"deploy/{f}: environment {k} is not a variable of `panodepth serve`")
    check_compose(image_env)
    check_k8s_cross(serve_env)
    if len(dashboard_queries()) < 15:
        fail("deploy/grafana/dashboards/panodepth.json: fewer queries than expected; did the panels move?")
    finish(f"cross-file checks (Dockerfiles, compose, k8s, Grafana provisioning; {len(serve_env)} serve variables known)")


def image_shell(dockerfile, prefix):
    stage = dockerfile_final_stage(dockerfile)
    env = dockerfile_env(stage)
    fix = lambda s: s.replace("/opt/panodepth", prefix)  # noqa: E731
    env = {k: fix(v).replace("$PATH", os.environ.get("PATH", "")) for k, v in env.items()}
    last = {n: r for n, r in stage}
    entry = [fix(x) for x in exec_form(last["ENTRYPOINT"])]
    cmd = [fix(x) for x in exec_form(last["CMD"])]
    hc = [fix(x) for x in exec_form(last["HEALTHCHECK"].split("CMD", 1)[1].strip())]
    q = lambda xs: " ".join(shlex.quote(x) for x in xs)  # noqa: E731
    print(f"IMAGE_ENV=({q(f'{k}={v}' for k, v in env.items())})")
    print(f"IMAGE_RUN=({q(entry + cmd)})")
    print(f"IMAGE_HEALTHCHECK=({q(hc)})")


def k8s_env(manifest):
    (doc,) = [d for d in load_all(manifest) if d["kind"] == "Deployment"]
    (c,) = doc["spec"]["template"]["spec"]["containers"]
    env = container_env(c)
    print(f"K8S_ENV=({' '.join(shlex.quote(f'{k}={v}') for k, v in env.items())})")


def prom_get(base, path, **params):
    url = f"{base}{path}?{urllib.parse.urlencode(params)}"
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            body = json.load(r)
    except urllib.error.HTTPError as e:
        body = json.load(e)
    return body


def prom_rules(base):
    body = prom_get(base, "/api/v1/rules")
    groups = body["data"]["groups"]
    rules = [r for g in groups for r in g["rules"]]
    want = sum(len(g["rules"]) for g in yaml.safe_load(open(os.path.join(DEPLOY, "prometheus", "rules", "panodepth.yml")))["groups"])
    if len(rules) != want:
        fail(f"Prometheus loaded {len(rules)} rules, deploy/prometheus/rules/panodepth.yml has {want}")
    for r in rules:
        if r.get("health") != "ok":
            fail(f"rule {r.get('name')}: health {r.get('health')}: {r.get('lastError')}")
    active = [f"{r['name']} ({r['state']})" for r in rules if r.get("type") == "alerting" and r.get("state") != "inactive"]
    if active:
        fail(f"alerts pending or firing against a healthy service: {active}")
    finish(f"Prometheus evaluated all {len(rules)} rules without error; no alert pending or firing")


def prom_dashboard(base, interval):
    queries = dashboard_queries()
    nonempty = set()
    for title, expr in queries:
        q = expr.replace("$__rate_interval", interval).replace("$job", ".*").replace("$instance", ".*")
        body = prom_get(base, "/api/v1/query", query=q)
        if body.get("status") != "success":
            fail(f"dashboard panel {title!r}: Prometheus refused {expr!r}: {body.get('error')}")
            continue
        if body["data"]["result"]:
            nonempty.add(title)
    for title in CORE_PANELS:
        if title not in nonempty:
            fail(f"dashboard panel {title!r} has no data although the service answered calls")
    finish(f"{len(queries)} dashboard queries evaluated by Prometheus; {len(nonempty)} panels/variables with data")


def main():
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "static":
        static(*args)
    elif cmd == "k8s-validate":
        k8s_validate()
    elif cmd == "crd-json":
        crd_json()
    elif cmd == "image-shell":
        image_shell(*args)
    elif cmd == "k8s-env":
        k8s_env(*args)
    elif cmd == "prom-rules":
        prom_rules(*args)
    elif cmd == "prom-dashboard":
        prom_dashboard(*args)
    else:
        sys.exit(f"unknown subcommand {cmd}\n{__doc__}")


if __name__ == "__main__":
    main()
