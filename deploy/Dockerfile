# Multi-stage image of MotionGlot Server, for a machine with Docker Hub (or a mirror of it) and
# crates.io. Build from the repository root (Docker 23+ or any BuildKit builder):
#   docker build -f deploy/Dockerfile -t motionglot-server .
# deploy/Dockerfile.dockerignore keeps target/ and other local output out of the build context.
# The image needs nothing at run time: the model bundle ships inside it.
#
# Without a registry (no rust or debian image to pull), build the binary on the host and use
# deploy/Dockerfile.runtime, which is this file's `runtime` stage on a prebuilt binary:
# deploy/container-smoke.sh does that with podman and a debootstrap base image.

FROM rust:1.95-bookworm AS build
WORKDIR /src
# The Cargo workspace: the root package `motionglot` (src/main.rs, src/cli/) and crates/core,
# crates/server (with build.rs, which compiles proto/ by protox: no system protoc), crates/lab.
COPY Cargo.toml Cargo.lock ./
COPY crates crates
COPY src src
COPY proto proto
# The registry and target caches persist between builds, so that a source edit does not rebuild
# the dependencies. The binary is copied out of the cache mount within the same step.
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    CARGO_INCREMENTAL=0 cargo build --release --locked -p motionglot \
    && install -D -m 0755 target/release/motionglot /out/motionglot

# Keep this stage in step with deploy/Dockerfile.runtime.
FROM debian:bookworm-slim AS runtime
# A fixed numeric uid/gid, so that Kubernetes' runAsNonRoot can check it without a passwd lookup.
RUN groupadd --system --gid 10001 motionglot \
    && useradd --system --uid 10001 --gid 10001 --home-dir /app --no-create-home \
       --shell /usr/sbin/nologin motionglot
WORKDIR /app
# Owned by root and not writable by the service: the container can run with a read-only root.
COPY --from=build /out/motionglot /usr/local/bin/motionglot
COPY models/motionglot-tiny /app/models/motionglot-tiny
USER 10001:10001
ENV MOTIONGLOT_HTTP_ADDR=0.0.0.0:8080 \
    MOTIONGLOT_GRPC_ADDR=0.0.0.0:50051 \
    MOTIONGLOT_BUNDLE=/app/models/motionglot-tiny \
    MOTIONGLOT_LOG_FORMAT=json \
    MOTIONGLOT_DRAIN_DELAY_MS=5000 \
    MOTIONGLOT_SHUTDOWN_GRACE_S=20
EXPOSE 8080 50051
LABEL org.opencontainers.image.title="MotionGlot Server" \
      org.opencontainers.image.description="Batched inference service for MotionGlot (HTTP 8080, gRPC 50051)" \
      org.opencontainers.image.licenses="Apache-2.0"
# SIGTERM (the default stop signal) starts the drain: readiness fails at once, the listeners close
# after MOTIONGLOT_DRAIN_DELAY_MS, running requests get MOTIONGLOT_SHUTDOWN_GRACE_S.
ENTRYPOINT ["/usr/local/bin/motionglot", "serve"]
