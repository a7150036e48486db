# The README's two commands: `make demo` and `make test`. Both set themselves up.
PYTHON ?= $(shell command -v python3.12 || command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint format bench openapi clean stop

install: $(STAMP)

$(STAMP): pyproject.toml scripts/install-postgis.sh
	bash scripts/install-postgis.sh
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: install
	$(BIN)/benthic demo

test: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: install
	$(BIN)/python bench/run_all.py

openapi: install
	$(BIN)/python -m service.openapi_export > openapi/openapi.json

stop:
	-$(BIN)/benthic stop-db

clean: stop
	rm -rf $(VENV) .benthic report
