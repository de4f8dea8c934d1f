# l2rsi service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t l2rsi .
# Untested by CI: no container engine runs on the project's machines. CI lints this file with
# hadolint and validates docker-compose.yml (scripts/check_deploy.sh). .dockerignore keeps
# target/, .deps/ and var/ out of the build context.

# The dependencies in their own layer: cargo-chef reduces the workspace to its manifests
# (recipe.json), so this layer is rebuilt only when Cargo.toml or Cargo.lock change.
FROM docker.io/library/rust:1.95-bookworm AS chef
RUN cargo install cargo-chef --version 0.1.78 --locked
WORKDIR /src

FROM chef AS plan
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip=23.* \
 && rm -rf /var/lib/apt/lists/*
COPY --from=plan /src/recipe.json recipe.json
RUN cargo chef cook --release --locked --recipe-path recipe.json
COPY . .
RUN scripts/setup.sh && cargo build --release --locked --bin l2rsi

FROM docker.io/library/debian:bookworm-slim
RUN useradd --system --uid 10001 --home /var/lib/l2rsi l2rsi && mkdir -p /var/lib/l2rsi && chown 10001 /var/lib/l2rsi
COPY --from=build /src/target/release/l2rsi /usr/local/bin/l2rsi
COPY --from=build /src/.deps/python/onnxruntime/capi/libonnxruntime.so.1.31.1 /usr/local/lib/l2rsi/
COPY --from=build /src/models /usr/local/share/l2rsi/models
COPY --from=build /src/config.toml /etc/l2rsi/config.toml
ENV L2RSI_CONFIG=/etc/l2rsi/config.toml \
    L2RSI_ONNXRUNTIME__DYLIB_PATH=/usr/local/lib/l2rsi/libonnxruntime.so.1.31.1 \
    L2RSI_ENCODER__MODEL=/usr/local/share/l2rsi/models/l2rsi-cnn-v4-small-int8.onnx \
    L2RSI_DATABASE__URL=sqlite:///var/lib/l2rsi/l2rsi.db \
    L2RSI_INDEX__CACHE_DIR=/var/lib/l2rsi/index \
    L2RSI_SERVER__BIND=0.0.0.0:8080
USER 10001
WORKDIR /var/lib/l2rsi
VOLUME /var/lib/l2rsi
EXPOSE 8080
# No curl in the image: the binary checks its own readiness.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD ["l2rsi", "health", "--url", "http://127.0.0.1:8080", "--timeout-s", "4"]
ENTRYPOINT ["l2rsi"]
CMD ["serve"]
