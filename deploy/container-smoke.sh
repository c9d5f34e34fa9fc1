#!/usr/bin/env bash
# Container smoke test of MotionGlot Server without an image registry.
#
#   deploy/container-smoke.sh [BINARY]          (or MOTIONGLOT_BINARY=path deploy/container-smoke.sh)
#
# On a Debian bookworm machine, as root: installs podman, debootstrap, runc and curl (apt) and a
# Python gRPC health client (PyPI, in a venv); makes a local debian:bookworm-slim base image with
# debootstrap when it is missing; builds deploy/Dockerfile.runtime on the binary (without BINARY it
# runs `cargo build --release --locked -p motionglot` first); runs the container the way the
# Kubernetes manifests do (uid 10001, read-only root, no capabilities, no privilege escalation);
# waits for /health/ready; makes one REST call and a grpc.health.v1 Check; runs a short bounded
# load on loopback (SMOKE_LOAD=0 skips it); prints the image size, the time to ready, the answers
# and the container's memory; stops the container (graceful drain) and removes it.
# Exits non-zero on any failure. All traffic goes to 127.0.0.1.
#
# Settings (environment):
#   MOTIONGLOT_BINARY      prebuilt binary (the first argument wins)
#   SMOKE_IMAGE            image tag to build              (localhost/motionglot-server:smoke)
#   BASE_IMAGE             runtime base image              (localhost/debian:bookworm-slim)
#   DEBIAN_MIRROR          for debootstrap                 (http://deb.debian.org/debian)
#   SMOKE_VENV             venv of the gRPC health client  (/tmp/motionglot-smoke-venv)
#   SMOKE_HTTP_PORT / SMOKE_GRPC_PORT   host ports on 127.0.0.1 (18080 / 15051)
#   SMOKE_READY_TIMEOUT_S  (120)   SMOKE_LOAD (1)   SMOKE_LOAD_CONCURRENCY (1,8,32)
#   SMOKE_MEMORY / SMOKE_CPUS  container limits, as in deploy/kubernetes/deployment.yaml (512m / 2)
#   SMOKE_RUNC             OCI runtime (/usr/sbin/runc: crun fails on hybrid cgroup hosts)
#   SMOKE_KEEP_IMAGE       1 keeps the built image in local storage (default), 0 removes it
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BINARY=${1:-${MOTIONGLOT_BINARY:-}}
IMAGE=${SMOKE_IMAGE:-localhost/motionglot-server:smoke}
BASE_IMAGE=${BASE_IMAGE:-localhost/debian:bookworm-slim}
DEBIAN_MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
VENV=${SMOKE_VENV:-/tmp/motionglot-smoke-venv}
HTTP_PORT=${SMOKE_HTTP_PORT:-18080}
GRPC_PORT=${SMOKE_GRPC_PORT:-15051}
READY_TIMEOUT_S=${SMOKE_READY_TIMEOUT_S:-120}
LOAD=${SMOKE_LOAD:-1}
LOAD_CONCURRENCY=${SMOKE_LOAD_CONCURRENCY:-1,8,32}
MEMORY=${SMOKE_MEMORY:-512m}
CPUS=${SMOKE_CPUS:-2}
RUNC=${SMOKE_RUNC:-/usr/sbin/runc}
KEEP_IMAGE=${SMOKE_KEEP_IMAGE:-1}
NAME=motionglot-smoke-$$
BASE_URL=http://127.0.0.1:$HTTP_PORT

log() { printf '[smoke %s] %s\n' "$(date +%H:%M:%S)" "$*"; }
die() { log "FAILED: $*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.2f", b - a }'; }
mib() { awk -v b="$1" 'BEGIN { printf "%.1f MiB", b / 1048576 }'; }
short() { head -c "${2:-240}" "$1" | tr '\n' ' '; [ "$(wc -c <"$1")" -le "${2:-240}" ] || printf '...'; }

[ "$(id -u)" = 0 ] || die "run as root: rootful podman with runc and cgroupfs"

WORK=$(mktemp -d /tmp/motionglot-smoke.XXXXXX)
PODMAN=(podman --runtime "$RUNC" --cgroup-manager=cgroupfs)
cleanup() {
    local rc=$?
    if podman container exists "$NAME" 2>/dev/null; then
        if [ "$rc" != 0 ]; then
            log "container log (last 40 lines):"
            "${PODMAN[@]}" logs --tail 40 "$NAME" 2>&1 || true
        fi
        "${PODMAN[@]}" rm -f -t 0 "$NAME" >/dev/null 2>&1 || true
    fi
    if [ "$KEEP_IMAGE" = 0 ]; then "${PODMAN[@]}" rmi -f "$IMAGE" >/dev/null 2>&1 || true; fi
    rm -rf "$WORK"
    [ "$rc" = 0 ] || log "smoke test failed (exit $rc)" >&2
}
trap cleanup EXIT

# --- 1. tools -----------------------------------------------------------------------------------
missing=()
command -v podman >/dev/null || missing+=(podman)
command -v debootstrap >/dev/null || missing+=(debootstrap)
[ -x "$RUNC" ] || missing+=(runc)
command -v curl >/dev/null || missing+=(curl)
command -v python3 >/dev/null || missing+=(python3)
python3 -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing ${missing[*]} (apt)"
    apt-get -o DPkg::Lock::Timeout=600 update -qq
    DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -qq "${missing[@]}" >/dev/null
fi
if ! "$VENV/bin/python" -c 'import grpc_health.v1.health_pb2' 2>/dev/null; then
    log "installing grpcio-health-checking into $VENV (PyPI)"
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check 'grpcio-health-checking>=1.60'
fi
log "podman $(podman version --format '{{.Client.Version}}'), runtime $("$RUNC" --version | head -1)"

# --- 2. binary ----------------------------------------------------------------------------------
if [ -z "$BINARY" ]; then
    command -v cargo >/dev/null || die "no binary given and no cargo: pass BINARY or MOTIONGLOT_BINARY"
    log "building the binary: cargo build --release --locked -p motionglot"
    (cd "$REPO" && cargo build --release --locked -p motionglot)
    BINARY=$REPO/target/release/motionglot
fi
[ -f "$BINARY" ] && [ -x "$BINARY" ] || die "not an executable binary: $BINARY"
"$BINARY" serve --help >/dev/null || die "$BINARY does not run here"
[ -f "$REPO/models/motionglot-tiny/config.json" ] || die "no model bundle at $REPO/models/motionglot-tiny"
log "binary $BINARY ($(mib "$(stat -c %s "$BINARY")"))"

# --- 3. base image ------------------------------------------------------------------------------
if ! "${PODMAN[@]}" image exists "$BASE_IMAGE"; then
    log "making $BASE_IMAGE with debootstrap (minbase bookworm from $DEBIAN_MIRROR)"
    rootfs=$WORK/rootfs
    debootstrap --variant=minbase bookworm "$rootfs" "$DEBIAN_MIRROR" >"$WORK/debootstrap.log" 2>&1 \
        || { tail -20 "$WORK/debootstrap.log"; die "debootstrap failed"; }
    # What debian:bookworm-slim leaves out: package caches and lists, manuals, locales, docs
    # (copyright files stay).
    rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/cache/apt/*.bin \
        "$rootfs"/var/lib/apt/lists/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
        "$rootfs"/usr/share/locale/* "$rootfs"/var/log/*.log
    find "$rootfs"/usr/share/doc -mindepth 1 ! -type d ! -name copyright -delete
    find "$rootfs"/usr/share/doc -mindepth 1 -type d -empty -delete
    tar -C "$rootfs" -c . | "${PODMAN[@]}" import --change 'CMD ["bash"]' - "$BASE_IMAGE" \
        >"$WORK/import.log" 2>&1 || { cat "$WORK/import.log"; die "podman import failed"; }
    rm -rf "$rootfs"
fi
base_size=$("${PODMAN[@]}" image inspect --format '{{.Size}}' "$BASE_IMAGE")
log "base image $BASE_IMAGE: $(mib "$base_size")"

# --- 4. runtime image ---------------------------------------------------------------------------
ctx=$WORK/context
mkdir -p "$ctx/models"
install -m 0755 "$BINARY" "$ctx/motionglot"
cp -a "$REPO/models/motionglot-tiny" "$ctx/models/"
log "building $IMAGE from deploy/Dockerfile.runtime"
t_build=$(now)
"${PODMAN[@]}" build --pull=never --ulimit nofile=4096:4096 --ulimit nproc=4096:4096 \
    --build-arg BASE_IMAGE="$BASE_IMAGE" -f "$REPO/deploy/Dockerfile.runtime" -t "$IMAGE" "$ctx" \
    >"$WORK/build.log" 2>&1 || { tail -30 "$WORK/build.log"; die "podman build failed"; }
build_s=$(secs "$t_build" "$(now)")
image_size=$("${PODMAN[@]}" image inspect --format '{{.Size}}' "$IMAGE")
image_user=$("${PODMAN[@]}" image inspect --format '{{.Config.User}}' "$IMAGE")
log "image $IMAGE: $(mib "$image_size") (built in ${build_s} s, user $image_user)"

# --- 5. run -------------------------------------------------------------------------------------
for port in "$HTTP_PORT" "$GRPC_PORT"; do
    if curl -s -o /dev/null --max-time 1 "http://127.0.0.1:$port/" 2>/dev/null; then
        die "port $port on 127.0.0.1 is taken (set SMOKE_HTTP_PORT / SMOKE_GRPC_PORT)"
    fi
done
log "starting container $NAME (read-only root, uid 10001, cap-drop ALL, no-new-privileges, memory $MEMORY, cpus $CPUS)"
t_run=$(now)
"${PODMAN[@]}" run -d --name "$NAME" \
    --ulimit nofile=4096:4096 --ulimit nproc=4096:4096 \
    --read-only --user 10001:10001 --cap-drop=ALL --security-opt=no-new-privileges \
    --memory "$MEMORY" --cpus "$CPUS" \
    -p "127.0.0.1:$HTTP_PORT:8080" -p "127.0.0.1:$GRPC_PORT:50051" \
    "$IMAGE" >/dev/null
ready_code=000
while :; do
    ready_code=$(curl -s -o "$WORK/ready.json" -w '%{http_code}' --max-time 2 "$BASE_URL/health/ready" || true)
    [ "$ready_code" = 200 ] && break
    state=$("${PODMAN[@]}" inspect --format '{{.State.Status}}' "$NAME" 2>/dev/null || echo gone)
    [ "$state" = running ] || die "container is $state before it became ready"
    [ "$(secs "$t_run" "$(now)" | cut -d. -f1)" -lt "$READY_TIMEOUT_S" ] \
        || die "not ready after ${READY_TIMEOUT_S} s (last /health/ready: $ready_code)"
    sleep 0.1
done
t_ready=$(now)
ready_s=$(secs "$t_run" "$t_ready")
# Process start (as podman recorded it) to ready, without podman's own set-up time.
started=$("${PODMAN[@]}" inspect --format '{{.State.StartedAt}}' "$NAME" | sed 's/ UTC$//; s/ [A-Z]*$//')
if started_s=$(date -d "$started" +%s.%N 2>/dev/null); then
    proc_ready_s="$(secs "$started_s" "$t_ready") s from process start"
else
    proc_ready_s="process start time unknown"
fi
log "ready after ${ready_s} s from 'podman run' (${proc_ready_s})"

pid=$("${PODMAN[@]}" inspect --format '{{.State.Pid}}' "$NAME")
rss() { awk '/^VmRSS:/ { printf "%.1f MiB", $2 / 1024 }' "/proc/$pid/status"; }
hwm() { awk '/^VmHWM:/ { printf "%.1f MiB", $2 / 1024 }' "/proc/$pid/status"; }
memcg=/sys/fs/cgroup/memory$(awk -F: '$2 == "memory" { print $3 }' "/proc/$pid/cgroup")
cg_usage() {
    if [ -r "$memcg/memory.usage_in_bytes" ]; then mib "$(cat "$memcg/memory.usage_in_bytes")"
    elif [ -r "/sys/fs/cgroup$(awk -F: '$1 == "0" { print $3 }' "/proc/$pid/cgroup")/memory.current" ]; then
        mib "$(cat "/sys/fs/cgroup$(awk -F: '$1 == "0" { print $3 }' "/proc/$pid/cgroup")/memory.current")"
    else echo "n/a"; fi
}
cg_peak() {
    if [ -r "$memcg/memory.max_usage_in_bytes" ]; then mib "$(cat "$memcg/memory.max_usage_in_bytes")"; else echo "n/a"; fi
}
podman_mem() { "${PODMAN[@]}" stats --no-stream --no-reset --format '{{.MemUsage}}' "$NAME" 2>/dev/null || echo "n/a"; }
rss_idle=$(rss); cg_idle=$(cg_usage); stats_idle=$(podman_mem)

# --- 6. the three answers -----------------------------------------------------------------------
ready_line="HTTP $ready_code $(short "$WORK/ready.json")"

motion_code=$(curl -sS -o "$WORK/motion.json" -w '%{http_code}' --max-time 120 \
    -H 'content-type: application/json' -d '{"text":"walk forward","options":{"seed":1}}' \
    "$BASE_URL/v1/robot/motion") || die "POST /v1/robot/motion: no answer"
[ "$motion_code" = 200 ] || die "POST /v1/robot/motion: HTTP $motion_code $(short "$WORK/motion.json")"
motion_summary=$(python3 - "$WORK/motion.json" <<'PY'
import json, sys
body = json.load(open(sys.argv[1]))
s = body["samples"][0]
end = s.get("end_pose") or {}
def fmt(v):
    return f"{v:.2f}" if isinstance(v, float) else str(v)
pose = ", ".join(f"{k}={fmt(v)}" for k, v in end.items()) if isinstance(end, dict) else str(end)
print(f'seed={body["seed"]} samples={len(body["samples"])} gait={s["gait"]} '
      f'tokens={len(s["tokens"])} frames={len(s["velocities"])} duration={fmt(s["duration_s"])} s '
      f'finish={s["finish_reason"]} end_pose=({pose})')
PY
) || die "POST /v1/robot/motion: unexpected body $(short "$WORK/motion.json")"
motion_line="HTTP $motion_code ($(stat -c %s "$WORK/motion.json") bytes) $motion_summary"

grpc_line=$("$VENV/bin/python" - "127.0.0.1:$GRPC_PORT" <<'PY'
import sys
import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

with grpc.insecure_channel(sys.argv[1]) as channel:
    stub = health_pb2_grpc.HealthStub(channel)
    answers = []
    for service in ("", "motionglot.v1.MotionGlotService"):
        reply = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=10)
        status = health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)
        answers.append(f'{service or "(server)"}: {status}')
        if reply.status != health_pb2.HealthCheckResponse.SERVING:
            print("; ".join(answers))
            sys.exit(1)
    print("; ".join(answers))
PY
) || die "gRPC health check: ${grpc_line:-no answer}"
rss_one=$(rss)

# --- 7. a short bounded load on loopback, for the memory figures ----------------------------------
load_line="skipped (SMOKE_LOAD=0)"
heavy_line="skipped (SMOKE_LOAD=0)"
if [ "$LOAD" != 0 ]; then
    log "load 1: motionglot bench serve --concurrency $LOAD_CONCURRENCY (robot REST, 48-token answers, 4 x concurrency requests per level)"
    (cd "$REPO" && timeout 600 "$BINARY" bench serve --url "$BASE_URL" --protocol rest \
        --concurrency "$LOAD_CONCURRENCY" --max-tokens 48 --level-timeout-s 180) \
        >"$WORK/load.jsonl" 2>"$WORK/load.err" \
        || { cat "$WORK/load.err"; die "load run failed"; }
    python3 - "$WORK/load.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    print(f'    concurrency {r["concurrency"]:>3}: {r["requests"]} requests, {r["errors"]} errors, '
          f'{r["requests_per_s"]:.1f} req/s, p50 {r["latency_ms"]["p50"]:.0f} ms, '
          f'p99 {r["latency_ms"]["p99"]:.0f} ms')
    if r["errors"]:
        sys.exit(1)
PY
    load_line="RSS $(rss), peak RSS (VmHWM) $(hwm), cgroup peak $(cg_peak)"
    log "load 2: 96 requests, 32 at a time, n=8 samples each: human motion with features (49 tokens) and robot motion (100 tokens)"
    python3 - "$BASE_URL" <<'PY' || die "load 2 failed"
import json, sys, time, urllib.request
from concurrent.futures import ThreadPoolExecutor

base = sys.argv[1]

def call(i):
    if i % 2:
        path = "/v1/human/motion"
        body = {"text": "a person walks forward and waves", "include_features": True,
                "options": {"seed": i, "n": 8, "max_tokens": 49}}
    else:
        path = "/v1/robot/motion"
        body = {"text": "walk forward, then turn left", "options": {"seed": i, "n": 8, "max_tokens": 100}}
    request = urllib.request.Request(base + path, json.dumps(body).encode(),
                                     {"content-type": "application/json"})
    start = time.time()
    with urllib.request.urlopen(request, timeout=300) as reply:
        return reply.status, len(reply.read()), time.time() - start

start = time.time()
with ThreadPoolExecutor(32) as pool:
    results = list(pool.map(call, range(96)))
ok = sum(1 for status, _, _ in results if status == 200)
print(f"    {len(results)} requests, {ok} answered 200, largest body {max(n for _, n, _ in results) / 1e6:.1f} MB, "
      f"slowest {max(t for _, _, t in results):.1f} s, {time.time() - start:.1f} s in all")
sys.exit(0 if ok == len(results) else 1)
PY
    heavy_line="RSS $(rss), peak RSS (VmHWM) $(hwm), cgroup peak $(cg_peak)"
fi
stats_end=$(podman_mem)

# --- 8. graceful stop ---------------------------------------------------------------------------
log "stopping (SIGTERM: drain, then exit)"
t_stop=$(now)
"${PODMAN[@]}" stop -t 40 "$NAME" >/dev/null
stop_s=$(secs "$t_stop" "$(now)")
exit_code=$("${PODMAN[@]}" inspect --format '{{.State.ExitCode}}' "$NAME")
"${PODMAN[@]}" logs "$NAME" >"$WORK/container.log" 2>&1 || true
drained=no
grep -q 'shutting down' "$WORK/container.log" && drained=yes
"${PODMAN[@]}" rm "$NAME" >/dev/null
[ "$exit_code" = 0 ] || die "container exited with $exit_code"

cat <<EOF

== MotionGlot container smoke test: passed
image              $IMAGE  $(mib "$image_size")  (base $BASE_IMAGE $(mib "$base_size"), $(awk -v a="$image_size" -v b="$base_size" 'BEGIN { printf "%.1f MiB", (a - b) / 1048576 }') added)
time to ready      ${ready_s} s from 'podman run' to 200 on /health/ready (${proc_ready_s})
GET /health/ready  $ready_line
POST /v1/robot/motion {"text":"walk forward","options":{"seed":1}}
                   $motion_line
grpc.health.v1     $grpc_line
memory, idle       (limit $MEMORY, cpus $CPUS) RSS $rss_idle, cgroup $cg_idle, podman stats $stats_idle
memory, 1 request  RSS $rss_one
memory, load 1     $load_line  (bench serve, concurrency $LOAD_CONCURRENCY)
memory, load 2     $heavy_line  (n=8 x 32 concurrent, human + robot)
                   podman stats at the end: $stats_end
stop               ${stop_s} s after SIGTERM (drain delay 5 s), exit code $exit_code, drain logged: $drained
container          $NAME removed
EOF
