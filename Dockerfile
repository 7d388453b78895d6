# tsvec planning studio, headless, in a container.
#
#   docker build -t tsvec .
#   docker run --rm -p 8080:8080 -v tsvec-data:/data tsvec
#
# The install steps live in scripts/install.sh, which CI (.ci/run) runs on a fresh Debian 12
# machine; this file only orders them for layer caching. See docs/deploy.md.
FROM python:3.11-slim-bookworm

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OPENBLAS_NUM_THREADS=1

WORKDIR /opt/tsvec

# System packages first (IPOPT + build tools for cyipopt, curl for the HEALTHCHECK): this layer
# only changes when the script does.
COPY scripts/install.sh scripts/install.sh
RUN bash scripts/install.sh --system-only --image

# Then the project itself, with the IPOPT baseline and the MP4 encoder of `tsvec ik --video`.
# GPU variant (see docs/deploy.md):
#   docker build --build-arg TSVEC_EXTRAS=ipopt,video,gpu -t tsvec:gpu .
# Ray worker image for `tsvec bench --ray` (see docs/benchmark_cluster.md):
#   docker build --build-arg TSVEC_EXTRAS=ipopt,video,cluster -t tsvec:cluster .
ARG TSVEC_EXTRAS=ipopt,video
COPY . .
RUN bash scripts/install.sh --python-only --image --extras "${TSVEC_EXTRAS}"

# An unprivileged user owns the data volume; nothing else is writable by it.
RUN groupadd --gid 10001 tsvec \
    && useradd --create-home --uid 10001 --gid 10001 --shell /usr/sbin/nologin tsvec \
    && mkdir -p /data \
    && chown tsvec:tsvec /data

# TSVEC_STUDIO_DATA_DIR: the studio's working folder (results, uploads). TSVEC_CACHE_DIR: scene
# and SDF caches and, in jax/, the compiled XLA programs (shared by tsvec serve, plan and bench).
# TSVEC_DATA_DIR / TSVEC_MESH_DIR: benchmark scenes and meshes, as `tsvec data fetch --data-dir
# /data` lays them out. TSVEC_STATIC_MESHES: the built-in meshes shipped in the source tree.
ENV TSVEC_STUDIO_DATA_DIR=/data \
    TSVEC_DATA_DIR=/data/benchmark_scenes \
    TSVEC_MESH_DIR=/data/meshes \
    TSVEC_CACHE_DIR=/data/cache \
    TSVEC_STATIC_MESHES=/opt/tsvec/static_meshes \
    TSVEC_HOST=0.0.0.0 \
    TSVEC_PORT=8080 \
    HOME=/home/tsvec

USER 10001:10001
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080

# Health: /healthz is 200 only when the planner worker reports (heartbeat) and a websocket to
# the studio receives the whole session state, i.e. when a browser can actually use it (GET /
# stays 200 even when every websocket is being closed). It needs no access token.
HEALTHCHECK --interval=30s --timeout=10s --start-period=120s --retries=3 \
    CMD ["curl", "--fail", "--silent", "--show-error", "--max-time", "8", "--output", "/dev/null", "http://127.0.0.1:8080/healthz"]

CMD ["tsvec", "serve", "--headless", "--host", "0.0.0.0", "--port", "8080", "--data-dir", "/data"]
