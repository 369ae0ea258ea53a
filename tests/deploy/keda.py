"""The part of KEDA's ScaledObject (keda.sh/v1alpha1) that hiviz uses, as a strict schema.

No Kubernetes schema bundle has KEDA's custom resources, so this model follows the fields of
KEDA's ScaledObject CRD (spec.scaleTargetRef, triggers, fallback, advanced) and forbids any other,
which catches misspelt fields the way `kubectl apply` against a cluster with KEDA would. The HPA
behavior block is checked against the Kubernetes schema itself (test_k8s.py).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ScaleTargetRef(Strict):
    name: str
    kind: str | None = None
    apiVersion: str | None = None
    envSourceContainerName: str | None = None


class Fallback(Strict):
    failureThreshold: int = Field(ge=1)
    replicas: int = Field(ge=0)


class HPAConfig(Strict):
    name: str | None = None
    behavior: dict[str, Any] | None = None


class Advanced(Strict):
    restoreToOriginalReplicaCount: bool | None = None
    horizontalPodAutoscalerConfig: HPAConfig | None = None


class AuthenticationRef(Strict):
    name: str
    kind: Literal["TriggerAuthentication", "ClusterTriggerAuthentication"] | None = None


# Metadata keys each scaler reads (KEDA's scaler docs); a key outside these is a typo.
SCALER_METADATA = {
    "metrics-api": {
        "url",
        "format",
        "valueLocation",
        "targetValue",
        "activationTargetValue",
        "unsafeSsl",
        "authMode",
        "method",
        "aggregateFromKubeServiceEndpoints",
    },
    "redis": {
        "address",
        "addressFromEnv",
        "host",
        "hostFromEnv",
        "port",
        "portFromEnv",
        "passwordFromEnv",
        "usernameFromEnv",
        "listName",
        "listLength",
        "activationListLength",
        "databaseIndex",
        "enableTLS",
        "unsafeSsl",
    },
}
REQUIRED_METADATA = {
    "metrics-api": {"url", "valueLocation", "targetValue"},
    "redis": {"listName"},
}


class Trigger(Strict):
    type: str
    name: str | None = None
    metadata: dict[str, str]
    metricType: Literal["AverageValue", "Value", "Utilization"] | None = None
    authenticationRef: AuthenticationRef | None = None
    useCachedMetrics: bool | None = None

    @model_validator(mode="after")
    def _known_metadata(self) -> Trigger:
        known = SCALER_METADATA.get(self.type)
        if known is None:
            raise ValueError(f"scaler {self.type!r} is not one this model knows")
        unknown = set(self.metadata) - known
        missing = REQUIRED_METADATA[self.type] - set(self.metadata)
        if unknown or missing:
            raise ValueError(f"{self.type}: unknown {sorted(unknown)}, missing {sorted(missing)}")
        if self.type == "metrics-api" and self.metadata.get("format", "json") not in (
            "json",
            "xml",
            "yaml",
            "prometheus",
        ):
            raise ValueError(f"metrics-api format {self.metadata['format']!r}")
        if self.type == "redis" and not (
            {"address", "addressFromEnv", "host", "hostFromEnv"} & set(self.metadata)
        ):
            raise ValueError("redis trigger without an address")
        return self


class ScaledObjectSpec(Strict):
    scaleTargetRef: ScaleTargetRef
    pollingInterval: int | None = Field(default=None, ge=1)
    cooldownPeriod: int | None = Field(default=None, ge=0)
    initialCooldownPeriod: int | None = Field(default=None, ge=0)
    idleReplicaCount: int | None = Field(default=None, ge=0)
    minReplicaCount: int | None = Field(default=None, ge=0)
    maxReplicaCount: int | None = Field(default=None, ge=1)
    fallback: Fallback | None = None
    advanced: Advanced | None = None
    triggers: list[Trigger] = Field(min_length=1)

    @model_validator(mode="after")
    def _bounds(self) -> ScaledObjectSpec:
        lo, hi = self.minReplicaCount or 0, self.maxReplicaCount or 100
        if lo > hi:
            raise ValueError(f"minReplicaCount {lo} > maxReplicaCount {hi}")
        return self


class Metadata(Strict):
    name: str
    namespace: str | None = None
    labels: dict[str, str] | None = None
    annotations: dict[str, str] | None = None


class ScaledObject(Strict):
    apiVersion: Literal["keda.sh/v1alpha1"]
    kind: Literal["ScaledObject"]
    metadata: Metadata
    spec: ScaledObjectSpec
