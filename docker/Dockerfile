# fisheyedet: build with `docker build -f docker/Dockerfile -t fisheyedet .` from the repository root.
# Serves every graph in /opt/fisheyedet/models: HTTP on 8080 (/v1, /health/*, /metrics), gRPC on 50051.

# Base images by tag: no registry is reachable from where this file is kept, so their digests
# are not known here. To pin, replace each tag with tag@sha256:DIGEST, the digest printed by
# `docker buildx imagetools inspect rust:1.95-slim-bookworm` (and debian:bookworm-slim).

# ---- build: the release binary and the pinned, checksum-verified ONNX Runtime library ----
FROM rust:1.95-slim-bookworm AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-pip pkg-config libturbojpeg0-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs ./
COPY src ./src
COPY proto ./proto
COPY benches ./benches
COPY scripts ./scripts
# install-ort.sh fetches onnxruntime==1.31.1 from PyPI and checks the wheel's and the library's sha256.
RUN ./scripts/install-ort.sh \
    && cargo build --release --locked --bin fisheyedet

# ---- runtime: slim Debian, non-root ----
FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl libturbojpeg0 \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 fisheyedet \
    && useradd --system --uid 10001 --gid 10001 --home-dir /opt/fisheyedet --shell /usr/sbin/nologin fisheyedet
COPY --from=build /src/target/release/fisheyedet /opt/fisheyedet/bin/fisheyedet
COPY --from=build /src/.ort/libonnxruntime.so.1.31.1 /opt/fisheyedet/lib/libonnxruntime.so.1.31.1
COPY models/*.onnx /opt/fisheyedet/models/
COPY rigs /opt/fisheyedet/rigs
ENV ORT_DYLIB_PATH=/opt/fisheyedet/lib/libonnxruntime.so.1.31.1 \
    FISHEYEDET_MODELS=/opt/fisheyedet/models \
    FISHEYEDET_RIGS=/opt/fisheyedet/rigs \
    FISHEYEDET_HTTP=0.0.0.0:8080 \
    FISHEYEDET_GRPC=0.0.0.0:50051 \
    FISHEYEDET_LOG_FORMAT=json \
    FISHEYEDET_SHUTDOWN_TIMEOUT_S=25 \
    RUST_LOG=info,ort=warn \
    HOME=/tmp
USER 10001:10001
WORKDIR /opt/fisheyedet
# 8080: HTTP API, /health/live, /health/ready, /metrics (Prometheus) unless FISHEYEDET_ADMIN is set.
# 50051: gRPC (+ health, reflection). 9090: the admin port when FISHEYEDET_ADMIN=0.0.0.0:9090.
# With TLS on (FISHEYEDET_TLS_CERT), the health check below needs https:// and curl -k.
EXPOSE 8080 50051 9090
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["curl", "-fsS", "http://127.0.0.1:8080/health/live"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/opt/fisheyedet/bin/fisheyedet"]
CMD ["serve"]
