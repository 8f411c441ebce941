# CPU image. Not built in CI (no Docker engine there); linted with hadolint.
#   docker build -f docker/Dockerfile --build-arg TORCH_INDEX_URL=<PyTorch's CPU wheel index> -t marl_restore .
#   docker run --rm --user "$(id -u):$(id -g)" -v "$PWD/data:/data" marl_restore +experiment=ieee13_masked
# docker/compose.yaml runs it against an MLflow tracking server.
FROM python:3.11-slim

# torch alone from PyTorch's CPU wheel index (its URL as a build argument, from PyTorch's install page):
# torch==2.13.0 from the default index is the multi-GB CUDA build.
ARG TORCH_INDEX_URL
RUN test -n "$TORCH_INDEX_URL" || { echo "error: build with --build-arg TORCH_INDEX_URL=<PyTorch's CPU wheel index>"; exit 1; } \
    && pip install --no-cache-dir "torch==2.13.0" --index-url "$TORCH_INDEX_URL"

WORKDIR /app
COPY pyproject.toml README.md ./
COPY marl_restore marl_restore
COPY conf conf
COPY feeders feeders
# The installed torch (2.13.0+cpu) satisfies the pin, so nothing pulls another build.
# DL3013 (pin versions): this is the project itself, its pins are in pyproject.toml.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[sweeps]"

# Feeders are third-party data: fetched and verified at build time into a world-readable folder.
ENV MARL_RESTORE_FEEDERS=/opt/feeders
RUN python -m marl_restore task=fetch_feeders hydra.run.dir=/tmp/fetch \
    && rm -rf /tmp/fetch && chmod -R a+rX /opt/feeders

# Everything a run writes (outputs/, mlflow.db, the optimum cache) goes under /data, writable by any
# user (docker run --user UID:GID); matplotlib's font cache goes to /tmp.
RUN mkdir -p /data && chmod 1777 /data
ENV XDG_CACHE_HOME=/data/.cache \
    MPLCONFIGDIR=/tmp/matplotlib \
    MLFLOW_TRACKING_URI=sqlite:////data/mlflow.db
VOLUME /data
WORKDIR /data
ENTRYPOINT ["python", "-m", "marl_restore"]
