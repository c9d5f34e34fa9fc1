# Multi-stage image of MotionGlot Server. Build from the repository root:
#   docker build -f deploy/Dockerfile -t motionglot-server .
# The build needs crates.io; the image needs nothing at run time (the model ships inside).

FROM rust:1.95-bookworm AS build
WORKDIR /src
# Dependencies first, so that source edits do not rebuild them.
COPY Cargo.toml Cargo.lock build.rs ./
COPY proto proto
RUN mkdir -p src && echo 'fn main() {}' > src/main.rs && echo '' > src/lib.rs \
    && CARGO_INCREMENTAL=0 cargo build --release --locked || true
COPY src src
RUN touch src/main.rs src/lib.rs && CARGO_INCREMENTAL=0 cargo build --release --locked

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 motionglot
WORKDIR /app
COPY --from=build /src/target/release/motionglot /usr/local/bin/motionglot
COPY models models
USER motionglot
ENV MOTIONGLOT_HTTP_ADDR=0.0.0.0:8080 \
    MOTIONGLOT_GRPC_ADDR=0.0.0.0:50051 \
    MOTIONGLOT_BUNDLE=/app/models/motionglot-tiny \
    MOTIONGLOT_LOG_FORMAT=json \
    MOTIONGLOT_DRAIN_DELAY_MS=5000
EXPOSE 8080 50051
ENTRYPOINT ["motionglot", "serve"]
