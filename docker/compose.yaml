# An MLflow tracking server and a trainer that logs to it. Not built or run in CI (no Docker engine there).
#   docker compose -f docker/compose.yaml up -d mlflow                  # UI: http://127.0.0.1:5000
#   docker compose -f docker/compose.yaml run --rm trainer +experiment=ieee13_masked seed=1
#   docker compose -f docker/compose.yaml run --rm trainer -m hydra/launcher=parallel +experiment=ieee13_masked seed=0,1
services:
  mlflow:
    image: marl_restore           # the trainer's image: it has mlflow
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        TORCH_INDEX_URL: ${TORCH_INDEX_URL:-}   # PyTorch's CPU wheel index; the build refuses an empty one
    entrypoint: ["mlflow", "server"]
    # sqlite backend and artifacts on a volume; clients upload artifacts through the server.
    # --allowed-hosts: MLflow 3 rejects Host headers other than localhost and private IPs (the trainer sends mlflow:5000).
    command: ["--host", "0.0.0.0", "--port", "5000", "--workers", "1",
              "--backend-store-uri", "sqlite:////mlflow/mlflow.db", "--artifacts-destination", "/mlflow/artifacts",
              "--allowed-hosts", "mlflow,mlflow:*,localhost,localhost:*,127.0.0.1,127.0.0.1:*"]
    ports:
      - "127.0.0.1:5000:5000"
    volumes:
      - mlflow:/mlflow
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:5000/health')"]
      interval: 5s
      timeout: 5s
      retries: 24                 # a cold server takes tens of seconds
  trainer:
    image: marl_restore
    depends_on:
      mlflow:
        condition: service_healthy
    user: "1000:1000"             # any user works: feeders are world-readable, runs write to /data
    environment:
      MLFLOW_TRACKING_URI: http://mlflow:5000
    volumes:
      - runs:/data                # run directories (outputs/, multirun/) and the optimum cache
    command: ["+experiment=ieee13_masked"]
volumes:
  mlflow:
  runs:
