# l2rsi service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t l2rsi .
# Not exercised in CI (no Docker engine on the project machines). .dockerignore keeps target/,
# .deps/ and var/ out of the build context.
FROM docker.io/library/rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip && rm -rf /var/lib/apt/lists/* \
 && scripts/setup.sh && cargo build --release --locked

FROM docker.io/library/debian:bookworm-slim
RUN useradd --system --home /var/lib/l2rsi l2rsi && mkdir -p /var/lib/l2rsi && chown l2rsi /var/lib/l2rsi
COPY --from=build /src/target/release/l2rsi /usr/local/bin/l2rsi
COPY --from=build /src/.deps/python/onnxruntime/capi/libonnxruntime.so.1.31.1 /usr/local/lib/l2rsi/
COPY --from=build /src/models /usr/local/share/l2rsi/models
COPY --from=build /src/config.toml /etc/l2rsi/config.toml
ENV L2RSI_CONFIG=/etc/l2rsi/config.toml \
    L2RSI_ONNXRUNTIME__DYLIB_PATH=/usr/local/lib/l2rsi/libonnxruntime.so.1.31.1 \
    L2RSI_ENCODER__MODEL=/usr/local/share/l2rsi/models/l2rsi-cnn-v2.onnx \
    L2RSI_DATABASE__URL=sqlite:///var/lib/l2rsi/l2rsi.db \
    L2RSI_INDEX__CACHE_DIR=/var/lib/l2rsi/index \
    L2RSI_SERVER__BIND=0.0.0.0:8080
USER l2rsi
WORKDIR /var/lib/l2rsi
VOLUME /var/lib/l2rsi
EXPOSE 8080
# No curl in the image: the binary checks its own readiness.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD ["l2rsi", "health", "--url", "http://127.0.0.1:8080", "--timeout-s", "4"]
ENTRYPOINT ["l2rsi"]
CMD ["serve"]
