# Two commands do all the set-up on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench results soak clean docker-smoke gallery

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,robots]'
	touch $(STAMP)

run: $(STAMP)  ## the interactive server on http://127.0.0.1:8080
	$(BIN)/lwa4-avoid serve

test: $(STAMP)  ## lint, type check and the whole test suite
	$(BIN)/ruff check robot app tests examples
	$(BIN)/ruff format --check robot app tests examples
	$(BIN)/mypy
	$(BIN)/pytest -q

bench: $(STAMP)
	$(BIN)/lwa4-avoid bench --json out/bench.json

gallery: $(STAMP)  ## record the paper's scenes into the static site static/ (lwa4-avoid gallery)
	$(BIN)/lwa4-avoid gallery

docker-smoke:  ## build the image and run the headless CI check in it (exit 2 without a Docker engine)
	scripts/docker-smoke.sh

results: $(STAMP)
	$(BIN)/lwa4-avoid run all --out docs/results

clean:
	rm -rf $(VENV) out
