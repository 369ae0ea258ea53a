"""deploy/k8s: kustomize output validated against the Kubernetes schemas and checked for what
the farm needs from it (persistence, probes, graceful scale-down, autoscaling inputs)."""

from __future__ import annotations

import copy
import re

import kubernetes_validate
import pytest
import redis
from rq import Queue

from tests.deploy.conftest import K8S, by_kind, kustomize, one, settings_from_env
from tests.deploy.keda import ScaledObject
from tests.deploy.redis_args import farm_persistence, redis_with_args
from worker.dispatch import ALL_QUEUES
from worker.workerproc import check_redis_policy

# The oldest Kubernetes still commonly run, and the newest the schema bundle knows.
K8S_VERSIONS = ("1.29.0", kubernetes_validate.utils.latest_version())


def pod_spec(doc: dict) -> dict:
    return doc["spec"]["template"]["spec"]


def container(doc: dict, name: str) -> dict:
    return next(c for c in pod_spec(doc)["containers"] if c["name"] == name)


def env_of(c: dict) -> dict[str, dict]:
    return {e["name"]: e for e in c.get("env", [])}


def config_map(docs) -> dict[str, str]:
    return one(docs, "ConfigMap", "hiviz-config")["data"]


def container_env(docs, doc: dict, name: str) -> dict[str, str | None]:
    """The environment the container gets: its ConfigMap, then its own entries (a secret
    reference stands as None: its value is not in the manifests)."""
    c = container(doc, name)
    env: dict[str, str | None] = {}
    for source in c.get("envFrom", []):
        env.update(one(docs, "ConfigMap", source["configMapRef"]["name"])["data"])
    for e in c.get("env", []):
        env[e["name"]] = e.get("value")
    return env


@pytest.mark.parametrize("overlay", ["base", "overlays/s3"])
@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_every_resource_validates_against_the_kubernetes_schema(overlay, version):
    docs = kustomize(K8S / overlay)
    checked = set()
    for doc in docs:
        if doc["apiVersion"].startswith("keda.sh/"):
            ScaledObject.model_validate(doc)
            behavior = doc["spec"]["advanced"]["horizontalPodAutoscalerConfig"]["behavior"]
            # The HPA KEDA creates carries this block verbatim: check it with the HPA schema.
            hpa = {
                "apiVersion": "autoscaling/v2",
                "kind": "HorizontalPodAutoscaler",
                "metadata": {"name": "keda-hpa-" + doc["metadata"]["name"]},
                "spec": {
                    "scaleTargetRef": {
                        "apiVersion": "apps/v1",
                        "kind": "Deployment",
                        "name": doc["spec"]["scaleTargetRef"]["name"],
                    },
                    "minReplicas": 1,
                    "maxReplicas": doc["spec"]["maxReplicaCount"],
                    "behavior": behavior,
                },
            }
            kubernetes_validate.validate(hpa, version, strict=True)
        else:
            kubernetes_validate.validate(doc, version, strict=True)
        checked.add(doc["kind"])
    assert checked >= {
        "StatefulSet",
        "Deployment",
        "Service",
        "ConfigMap",
        "PodDisruptionBudget",
        "ScaledObject",
        "NetworkPolicy",
    }


def test_the_schema_check_catches_mistakes(k8s_base):
    worker = copy.deepcopy(one(k8s_base, "Deployment", "hiviz-worker"))
    pod_spec(worker)["terminationGracePeriod"] = 60  # misspelt
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(worker, K8S_VERSIONS[0], strict=True)
    scaled = copy.deepcopy(one(k8s_base, "ScaledObject", "hiviz-worker"))
    scaled["spec"]["triggers"][0]["metadata"]["valueLocaton"] = "x"
    with pytest.raises(ValueError):
        ScaledObject.model_validate(scaled)


def test_every_container_has_an_image_resources_and_a_non_root_user(k8s_base, k8s_s3):
    for docs in (k8s_base, k8s_s3):
        for doc in by_kind(docs, "Deployment") + by_kind(docs, "StatefulSet"):
            spec = pod_spec(doc)
            assert spec["securityContext"]["runAsNonRoot"] is True
            for c in spec["containers"]:
                assert c.get("image"), f"{doc['metadata']['name']}/{c['name']} has no image"
                res = c["resources"]
                assert res["requests"]["cpu"] and res["requests"]["memory"]
                assert res["limits"]["memory"]
                assert c["securityContext"]["allowPrivilegeEscalation"] is False


def test_redis_statefulset_runs_with_the_farm_policy(k8s_base, tmp_path):
    sts = one(k8s_base, "StatefulSet", "hiviz-redis")
    c = container(sts, "redis")
    args = [a.replace("$(REDIS_PASSWORD)", "pw-for-test") for a in c["args"]]
    # (the helper's own --port, --bind and --dir come last, and Redis keeps the last of each)
    with redis_with_args(args, tmp_path / "redis", password="pw-for-test") as client:
        cfg = farm_persistence(client)
        assert (cfg["appendonly"], cfg["appendfsync"], cfg["maxmemory-policy"]) == (
            "yes",
            "everysec",
            "noeviction",
        )
        check_redis_policy(client)
    assert env_of(c)["REDIS_PASSWORD"]["valueFrom"]["secretKeyRef"]["name"] == "hiviz-redis"
    # Room for the fork that rewrites the append-only file: up to a second copy of the data.
    maxmemory_gb = int(re.fullmatch(r"(\d+)gb", c["args"][c["args"].index("--maxmemory") + 1])[1])
    limit_gib = int(re.fullmatch(r"(\d+)Gi", c["resources"]["limits"]["memory"])[1])
    assert 2 * maxmemory_gb <= limit_gib
    claim = sts["spec"]["volumeClaimTemplates"][0]
    assert any(
        m["name"] == claim["metadata"]["name"] and m["mountPath"] == "/data"
        for m in c["volumeMounts"]
    )
    svc = one(k8s_base, "Service", sts["spec"]["serviceName"])
    assert svc["spec"]["selector"].items() <= sts["spec"]["template"]["metadata"]["labels"].items()
    assert not by_kind(k8s_base, "Secret"), "no secret may ship with a value"


def test_api_probes_and_service(k8s_base):
    api = one(k8s_base, "Deployment", "hiviz-api")
    c = container(api, "api")
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"
    port_names = {p["name"]: p["containerPort"] for p in c["ports"]}
    svc = one(k8s_base, "Service", "hiviz-api")
    assert svc["spec"]["ports"][0]["targetPort"] in port_names
    assert svc["spec"]["selector"].items() <= api["spec"]["template"]["metadata"]["labels"].items()


def test_workers_outlive_their_longest_task(k8s_base):
    worker = one(k8s_base, "Deployment", "hiviz-worker")
    settings = settings_from_env(container_env(k8s_base, worker, "worker"))
    grace = pod_spec(worker)["terminationGracePeriodSeconds"]
    assert grace >= settings.task_timeout + 30
    # The kubelet's SIGTERM is the worker's warm shutdown. A preStop hook that ended before the
    # worker left would make it a second SIGTERM: a cold shutdown, the task killed.
    assert "preStop" not in container(worker, "worker").get("lifecycle", {})
    # The per-task memory cap leaves room for the worker process under the container limit.
    limit = container(worker, "worker")["resources"]["limits"]["memory"]
    limit_mib = int(re.fullmatch(r"(\d+)Gi", limit)[1]) * 1024
    assert settings.task_memory_mb + 512 <= limit_mib
    # The pack cache stays under its volume's size (past it the kubelet evicts the pod).
    volumes = {v["name"]: v for v in pod_spec(worker)["volumes"]}
    mount = next(m for m in container(worker, "worker")["volumeMounts"] if m["mountPath"] == settings.cache_dir)
    size_gib = int(re.fullmatch(r"(\d+)Gi", volumes[mount["name"]]["emptyDir"]["sizeLimit"])[1])
    assert 0 < settings.cache_max_bytes <= (size_gib - 2) * 2**30
    # and a node is not promised less than its workers may take (the planner fills every cap).
    assert container(worker, "worker")["resources"]["requests"]["memory"] == limit


def test_env_names_are_settings_fields(k8s_base, k8s_s3, hiviz_env_names):
    for docs in (k8s_base, k8s_s3):
        assert set(config_map(docs)) <= hiviz_env_names
        for doc in by_kind(docs, "Deployment"):
            for c in pod_spec(doc)["containers"]:
                names = {n for n in env_of(c) if n.startswith("HIVIZ_")}
                assert names <= hiviz_env_names, (
                    f"{doc['metadata']['name']}: {names - hiviz_env_names}"
                )
                env = container_env(docs, doc, c["name"])
                # The URL's password reference is expanded by Kubernetes from an earlier entry.
                refs = re.findall(r"\$\((\w+)\)", env["HIVIZ_REDIS_URL"])
                names_before = list(env_of(c))
                assert refs and all(
                    names_before.index(r) < names_before.index("HIVIZ_REDIS_URL") for r in refs
                )
                settings_from_env(
                    {
                        **env,
                        "HIVIZ_REDIS_URL": "redis://:pw@hiviz-redis:6379/0",
                        "HIVIZ_STORAGE_OPTIONS": "{}",
                    }
                )


def test_autoscaling_counts_queued_and_running_tasks(k8s_base):
    scaled = ScaledObject.model_validate(one(k8s_base, "ScaledObject", "hiviz-worker")).spec
    worker = one(k8s_base, "Deployment", "hiviz-worker")
    assert scaled.scaleTargetRef.name == worker["metadata"]["name"]
    assert scaled.minReplicaCount >= 1 and scaled.maxReplicaCount >= 8
    by_type = {}
    for t in scaled.triggers:
        by_type.setdefault(t.type, []).append(t)
    outstanding = by_type["metrics-api"][0].metadata
    assert outstanding["url"].startswith("http://hiviz-api.")
    assert outstanding["url"].endswith(":8000/metrics")
    assert outstanding["valueLocation"] == "hiviz_tasks_outstanding"
    assert float(outstanding["targetValue"]) == 1.0
    # The queue-length floor watches exactly the lists RQ keeps the farm's queues in.
    assert {t.metadata["listName"] for t in by_type["redis"]} == {
        Queue(name, connection=redis.Redis()).key for name in ALL_QUEUES
    }
    env_names = set(env_of(container(worker, scaled.scaleTargetRef.envSourceContainerName)))
    namespace = worker["metadata"]["namespace"]  # kustomization.yaml's
    for t in by_type["redis"]:
        assert t.metadata["passwordFromEnv"] in env_names
        # KEDA's operator runs in a namespace of its own: the addresses name the farm's.
        assert t.metadata["address"] == f"hiviz-redis.{namespace}.svc:6379"
    assert outstanding["url"] == f"http://hiviz-api.{namespace}.svc:8000/metrics"
    # Jobs are cut for the workers the autoscaler may add, not only the one up when they come.
    api = one(k8s_base, "Deployment", "hiviz-api")
    assert int(container_env(k8s_base, api, "api")["HIVIZ_PLAN_WORKERS"]) == scaled.maxReplicaCount


def test_disruption_budgets_and_network_policy_select_real_pods(k8s_base):
    labels = {
        d["metadata"]["name"]: d["spec"]["template"]["metadata"]["labels"]
        for d in by_kind(k8s_base, "Deployment") + by_kind(k8s_base, "StatefulSet")
    }
    for pdb in by_kind(k8s_base, "PodDisruptionBudget"):
        sel = pdb["spec"]["selector"]["matchLabels"].items()
        assert [n for n, lab in labels.items() if sel <= lab.items()] == [pdb["metadata"]["name"]]
    worker_pdb = one(k8s_base, "PodDisruptionBudget", "hiviz-worker")
    assert worker_pdb["spec"]["maxUnavailable"] == 1
    policy = one(k8s_base, "NetworkPolicy", "hiviz-redis")
    allowed = policy["spec"]["ingress"][0]["from"][0]["podSelector"]["matchLabels"].items()
    assert allowed <= labels["hiviz-api"].items() and allowed <= labels["hiviz-worker"].items()


def test_s3_overlay_drops_the_shared_volume(k8s_s3):
    assert not by_kind(k8s_s3, "PersistentVolumeClaim")
    assert config_map(k8s_s3)["HIVIZ_STORAGE_URL"].startswith("s3://")
    for name, cname in (("hiviz-api", "api"), ("hiviz-worker", "worker")):
        doc = one(k8s_s3, "Deployment", name)
        assert [c["name"] for c in pod_spec(doc)["containers"]] == [cname]
        ref = env_of(container(doc, cname))["HIVIZ_STORAGE_OPTIONS"]["valueFrom"]["secretKeyRef"]
        assert ref["name"] == "hiviz-s3"
        volumes = {v["name"]: v for v in pod_spec(doc)["volumes"]}
        assert "persistentVolumeClaim" not in volumes["results"]


def test_every_reference_between_the_manifests_resolves(k8s_base, k8s_s3):
    """A probe on a port the container does not open, a Service to a port no pod has, a Redis
    URL or a claim naming nothing, an image no build makes, a pod with the cluster's API token,
    a TLS ingress's scheme dropped: each passed the earlier checks (found by the deployment
    helper, who mutated the manifests one way at a time)."""
    from tests.deploy.test_dockerfile import stages

    targets = set(stages())  # the Dockerfile's build targets: images are named hiviz-<target>
    for docs in (k8s_base, k8s_s3):
        claims = {d["metadata"]["name"] for d in by_kind(docs, "PersistentVolumeClaim")}
        services = {d["metadata"]["name"]: d for d in by_kind(docs, "Service")}
        for doc in by_kind(docs, "Deployment") + by_kind(docs, "StatefulSet"):
            spec, labels = pod_spec(doc), doc["spec"]["template"]["metadata"]["labels"]
            assert spec["automountServiceAccountToken"] is False, doc["metadata"]["name"]
            templates = {t["metadata"]["name"] for t in doc["spec"].get("volumeClaimTemplates", [])}
            for v in spec.get("volumes", []):
                if "persistentVolumeClaim" in v:
                    assert v["persistentVolumeClaim"]["claimName"] in claims, v
            for c in spec["containers"]:
                ports = {p.get("name") for p in c.get("ports", [])} | {p["containerPort"] for p in c.get("ports", [])}
                for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
                    if probe in c:
                        check = c[probe].get("httpGet") or c[probe].get("tcpSocket")
                        if check:
                            assert check["port"] in ports, (doc["metadata"]["name"], probe, check["port"])
                mounts = {m["name"] for m in c.get("volumeMounts", [])}
                assert mounts <= {v["name"] for v in spec.get("volumes", [])} | templates, c["name"]
                image = c["image"].rsplit(":", 1)[0]
                if image.startswith("hiviz-"):
                    assert image.removeprefix("hiviz-") in targets, c["image"]
                for s in services.values():
                    if s["spec"].get("selector", {}).items() <= labels.items():
                        for p in s["spec"]["ports"]:
                            assert p.get("targetPort", p["port"]) in ports, (s["metadata"]["name"], p)
                url = container_env(docs, doc, c["name"]).get("HIVIZ_REDIS_URL")
                if url:
                    host, port = re.fullmatch(r"redis://:\$\(\w+\)@([\w.-]+):(\d+)/\d+", url).groups()
                    redis_svc = services[host.split(".")[0]]
                    redis_sts = one(docs, "StatefulSet", "hiviz-redis")
                    assert redis_svc["spec"]["selector"].items() <= redis_sts["spec"]["template"]["metadata"]["labels"].items()
                    assert int(port) in {p["port"] for p in redis_svc["spec"]["ports"]}
        api = container(one(docs, "Deployment", "hiviz-api"), "api")
        assert env_of(api)["FORWARDED_ALLOW_IPS"]["value"], "the ingress's X-Forwarded-Proto is dropped"


def test_readme_builds_the_images_the_kustomization_deploys():
    """README's Kubernetes steps applied manifests naming hiviz-api:0.1.0, an image no step
    built or pushed (found by the deployment helper)."""
    import yaml

    from tests.deploy.conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    images = yaml.safe_load((K8S / "base" / "kustomization.yaml").read_text())["images"]
    for image in images:
        target, name, tag = image["name"].removeprefix("hiviz-"), image["name"], image["newTag"]
        assert re.search(rf"--target {target} +-t \S+/{name}:{re.escape(tag)} ", readme), image
        assert re.search(rf"docker push \S+/{name}:{re.escape(tag)}\b", readme), image
