# gcvla-serve image: gcvla_server, gcvla_client and gcvla-model on Debian 12
# (bookworm), running as uid 10001 and writing nothing to disk, so a
# read-only root filesystem works. From the repository root:
#
#   docker build -f deploy/docker/Dockerfile -t gcvla-serve:0.1.0 .
#   docker run --rm --read-only --user 10001:10001 -p 50051:50051 -p 9464:9464 gcvla-serve:0.1.0
#
# The build steps live in deploy/docker/build.sh (CI runs it on the host,
# tests/deploy/): this file installs the Debian packages and sequences it.
# docs/DEPLOY.md has the rest (TLS, tokens, state keys, Kubernetes).

# Base images are named by tag, not pinned by digest: no registry is
# reachable where this project is built and tested, so no digest could be
# read or checked here (and a made-up one would be worse than none). Where
# a registry is reachable, pin both FROM lines to what you pulled:
#   docker pull debian:bookworm && docker pull debian:bookworm-slim
#   docker inspect --format '{{index .RepoDigests 0}}' debian:bookworm-slim
# and write FROM debian:bookworm-slim@sha256:<that digest>. The image this
# builds is pinned by digest where it is deployed
# (deploy/k8s/overlays/example).

# ---- builder: the project's own dependency script, then build.sh ----------
FROM debian:bookworm AS builder
ARG DEBIAN_FRONTEND=noninteractive
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN bash deploy/install-deps.sh && rm -rf /var/lib/apt/lists/*
# Only what the three targets build from (not build/, not docs/).
COPY CMakeLists.txt ./
COPY proto proto
COPY metrics metrics
COPY models models
COPY scheduler scheduler
COPY server server
COPY client client
COPY deploy/docker deploy/docker
RUN bash deploy/docker/build.sh --source /src --build-dir /build --out /stage

# ---- runtime: the runtime libraries build.sh listed, the staged files ------
FROM debian:bookworm-slim
ARG DEBIAN_FRONTEND=noninteractive
COPY --from=builder /stage/runtime-packages.txt /tmp/runtime-packages.txt
RUN apt-get update \
 && xargs --arg-file=/tmp/runtime-packages.txt \
      apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt \
 && groupadd --system --gid 10001 gcvla \
 && useradd --system --uid 10001 --gid 10001 --no-create-home \
      --home-dir /nonexistent --shell /usr/sbin/nologin gcvla
COPY --from=builder /stage/rootfs/ /

# Numeric, so Kubernetes' runAsNonRoot can verify it without /etc/passwd.
USER 10001:10001
# gRPC (PolicyService, grpc.health.v1, reflection) and the HTTP side port
# (/metrics, /healthz, /readyz).
EXPOSE 50051 9464
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
  CMD ["/usr/local/bin/gcvla-healthcheck", "127.0.0.1:50051"]
# Arguments after the image name replace CMD only; a flag given twice takes
# its last value, so `--listen=...` there overrides the one here.
ENTRYPOINT ["/usr/local/bin/gcvla_server", "--listen=0.0.0.0:50051", "--metrics_address=0.0.0.0:9464"]
CMD ["--model_dir=/opt/gcvla/models/tiny"]
