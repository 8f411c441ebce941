# CPU image: docker build -f docker/Dockerfile -t marl_restore . && docker run --rm marl_restore
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends make && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md Makefile ./
COPY marl_restore marl_restore
COPY conf conf
COPY feeders feeders
RUN pip install --no-cache-dir "torch==2.13.0" && pip install --no-cache-dir -e .
# Feeders are third-party data: fetched into the image's cache at build time, verified by manifest.
RUN python -m marl_restore task=fetch_feeders hydra.run.dir=/tmp/fetch
ENV MLFLOW_TRACKING_URI=sqlite:////data/mlflow.db
VOLUME /data
WORKDIR /data
ENTRYPOINT ["python", "-m", "marl_restore"]
