# One command each: `make run` (set up + main job), `make test` (set up + test suite), `make ui`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell sha256sum pyproject.toml | cut -c1-12)
ARGS ?=
UI_PORT ?= 5000

.PHONY: setup run test test-all ui benchmark clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned, so no other requirement pulls a multi-GB CUDA build by accident
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev,sweeps]"
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(PY) -m marl_restore $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(ARGS)

test-all: $(STAMP)
	$(PY) -m pytest -q -m "slow or not slow" $(ARGS)

ui: $(STAMP)   # the links to open first (task=ui_links: training runs, the gaps view, compare pages), then the UI
	-@$(PY) -m marl_restore task=ui_links tracking.uri=sqlite:///$(CURDIR)/mlflow.db ui.url=http://127.0.0.1:$(UI_PORT) \
		hydra.run.dir=$(CURDIR)/outputs/ui_links
	@echo "MLflow UI: http://127.0.0.1:$(UI_PORT) (MLflow 3 opens experiments in its GenAI view: use the links above)"
	$(VENV)/bin/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db --port $(UI_PORT)

benchmark: $(STAMP)   # e.g. make benchmark ARGS='+experiment=ieee8500_masked'
	$(PY) -m marl_restore task=benchmark $(ARGS)

clean:
	rm -rf outputs multirun mlruns mlflow.db .pytest_cache
