#!/usr/bin/env bash
# Validates every manifest under deploy/kubernetes/ against the Kubernetes JSON schemas, offline once
# the validator is installed: kubernetes-validate (PyPI) bundles the schemas of each Kubernetes
# release and is installed into a venv on first use.
#
#   deploy/kubernetes/validate.sh                      # Kubernetes 1.31 (oldest supported) and 1.37
#   KUBERNETES_VERSIONS="1.33.0" deploy/kubernetes/validate.sh
#
# Strict schemas: unknown or misspelt fields are errors, as are kinds without a bundled schema,
# except custom resources of the groups in CUSTOM_GROUPS (the optional PodMonitor), which are only
# parsed and checked for apiVersion/kind/metadata.name/spec. Then a few checks of this service's
# own rules: selectors match the pod labels, the HPA and probes point at what exists, and
# terminationGracePeriodSeconds exceeds drain delay + shutdown grace. Exits non-zero on any error.
#
# Settings: KUBERNETES_VERSIONS ("1.31.0 1.37.0"), KUBERNETES_VALIDATE_VERSION (1.37.0, the
# validator release; it bundles schemas up to its own Kubernetes version), KUBE_VALIDATE_VENV
# (/tmp/motionglot-kubeval-venv), PYTHON (python3).
set -euo pipefail

DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
VERSIONS=${KUBERNETES_VERSIONS:-1.31.0 1.37.0}
VALIDATOR_VERSION=${KUBERNETES_VALIDATE_VERSION:-1.37.0}
VENV=${KUBE_VALIDATE_VENV:-/tmp/motionglot-kubeval-venv}
PYTHON=${PYTHON:-python3}

have=$("$VENV/bin/python" -c 'import kubernetes_validate; print(kubernetes_validate.__version__)' 2>/dev/null || true)
if [ "$have" != "$VALIDATOR_VERSION" ]; then
    echo "installing kubernetes-validate==$VALIDATOR_VERSION into $VENV"
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check "kubernetes-validate==$VALIDATOR_VERSION"
fi

mapfile -t files < <(find "$DIR" -type f \( -name '*.yaml' -o -name '*.yml' \) | sort)
[ "${#files[@]}" -gt 0 ] || { echo "no manifests under $DIR" >&2; exit 1; }

"$VENV/bin/python" - "$DIR" "$VERSIONS" "${files[@]}" <<'PY'
import os
import sys

import kubernetes_validate
import yaml

CUSTOM_GROUPS = {"monitoring.coreos.com"}

root, versions, files = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
errors = 0
resources = []


def fail(where, message):
    global errors
    errors += 1
    print(f"ERROR {where}: {message}")


print(f"kubernetes-validate {kubernetes_validate.__version__}, strict schemas, "
      f"Kubernetes {', '.join(versions)}")
for path in files:
    rel = os.path.relpath(path, os.path.dirname(os.path.dirname(root)))
    try:
        with open(path) as f:
            docs = [d for d in yaml.safe_load_all(f) if d is not None]
    except yaml.YAMLError as e:
        fail(rel, f"not YAML: {e}")
        continue
    if not docs:
        fail(rel, "no resources")
    for doc in docs:
        if not isinstance(doc, dict) or "kind" not in doc or "apiVersion" not in doc:
            fail(rel, "a document without apiVersion/kind")
            continue
        name = f'{doc["kind"]}/{(doc.get("metadata") or {}).get("name", "?")}'
        group = doc["apiVersion"].split("/")[0] if "/" in doc["apiVersion"] else ""
        if group in CUSTOM_GROUPS:
            missing = [k for k in ("apiVersion", "kind", "metadata", "spec") if not doc.get(k)]
            if missing or not doc["metadata"].get("name") or not isinstance(doc["spec"], dict):
                fail(rel, f"{name}: custom resource lacks {missing or ['metadata.name/spec']}")
            else:
                print(f"ok    {rel}: {name} ({doc['apiVersion']}: custom resource, parsed only)")
            continue
        resources.append((rel, doc))
        for version in versions:
            try:
                kubernetes_validate.validate(doc, version, strict=True)
            except kubernetes_validate.ValidationError as e:
                at = "/".join(str(p) for p in e.path) or "(top)"
                fail(rel, f"{name} against {version}: {at}: {e.message}")
            except kubernetes_validate.SchemaNotFoundError:
                fail(rel, f"{name}: no schema for {doc['apiVersion']} in Kubernetes {version}")
            except Exception as e:  # unsupported version, unreadable schema
                fail(rel, f"{name} against {version}: {type(e).__name__}: {e}")
            else:
                print(f"ok    {rel}: {name} (Kubernetes {version})")

# The service's own rules, across files.
by_kind = {}
for rel, doc in resources:
    by_kind.setdefault(doc["kind"], []).append((rel, doc))
deployments = {d["metadata"]["name"]: (rel, d) for rel, d in by_kind.get("Deployment", [])}
for dname, (rel, dep) in deployments.items():
    pod = dep["spec"]["template"]
    labels = pod["metadata"].get("labels", {})
    if any(labels.get(k) != v for k, v in dep["spec"]["selector"].get("matchLabels", {}).items()):
        fail(rel, f"Deployment/{dname}: selector does not match the pod labels")
    spec = pod["spec"]
    for c in spec["containers"]:
        env = {e["name"]: e.get("value") for e in c.get("env", [])}
        drain_s = int(env.get("MOTIONGLOT_DRAIN_DELAY_MS", "0")) / 1000
        grace_s = int(env.get("MOTIONGLOT_SHUTDOWN_GRACE_S", "20"))
        term = spec.get("terminationGracePeriodSeconds", 30)
        if term <= drain_s + grace_s:
            fail(rel, f"terminationGracePeriodSeconds {term} <= drain delay {drain_s:g} s "
                      f"+ shutdown grace {grace_s} s")
        else:
            print(f"ok    {rel}: terminationGracePeriodSeconds {term} > drain {drain_s:g} s "
                  f"+ grace {grace_s} s")
        ports = {p.get("name") for p in c.get("ports", [])}
        for probe in ("startupProbe", "livenessProbe", "readinessProbe"):
            get = (c.get(probe) or {}).get("httpGet")
            if not get:
                fail(rel, f"{c['name']}: no {probe} httpGet")
            elif get["port"] not in ports and not isinstance(get["port"], int):
                fail(rel, f"{c['name']}: {probe} port {get['port']} is not a container port")
        sc = c.get("securityContext", {})
        pod_sc = spec.get("securityContext", {})
        if not (sc.get("readOnlyRootFilesystem") and sc.get("allowPrivilegeEscalation") is False
                and "ALL" in sc.get("capabilities", {}).get("drop", [])
                and (sc.get("runAsNonRoot") or pod_sc.get("runAsNonRoot"))):
            fail(rel, f"{c['name']}: securityContext is weaker than read-only/non-root/drop ALL")
    for kind in ("Service", "PodDisruptionBudget"):
        for srel, s in by_kind.get(kind, []):
            sel = s["spec"]["selector"]
            sel = sel.get("matchLabels", {}) if kind == "PodDisruptionBudget" else sel
            if any(labels.get(k) != v for k, v in sel.items()):
                fail(srel, f"{kind}/{s['metadata']['name']}: selector matches no Deployment pods")
for rel, hpa in by_kind.get("HorizontalPodAutoscaler", []):
    target = hpa["spec"]["scaleTargetRef"]
    if target["kind"] != "Deployment" or target["name"] not in deployments:
        fail(rel, f"HPA targets {target['kind']}/{target['name']}, not a Deployment here")

print(f"{len(files)} files, {errors} error(s)")
sys.exit(1 if errors else 0)
PY
