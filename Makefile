# The README's two commands: `make demo` and `make test`. Both set themselves up.
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint format bench openapi clean stop fuzz

install: $(STAMP)

$(STAMP): pyproject.toml scripts/install-postgis.sh scripts/bootstrap-venv.sh scripts/install-system-packages.sh scripts/vendor-web-assets.sh
	bash scripts/install-postgis.sh
	bash scripts/install-system-packages.sh
	bash scripts/bootstrap-venv.sh $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	bash scripts/vendor-web-assets.sh
	touch $(STAMP)

demo: install
	$(BIN)/benthic demo

test: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q
	$(BIN)/python scripts/fuzz.py --max-time 60 --delete-time 15 --seed 20261216   # the bounded CI pass of `make fuzz`: a fixed seed, so a red CI reproduces; `make fuzz` draws a new one each run
	$(BIN)/python scripts/fuzz_quad_union.py --sets 1000 --seed 20261225   # the bounded pass of the coverage union's fuzz, ~10 s

# schemathesis against the served OpenAPI document, every check, about 5 minutes; then the coverage
# union against GEOS on 20,000 sets, about 3 minutes
fuzz: install
	$(BIN)/python scripts/fuzz.py --max-time 270 --delete-time 30
	$(BIN)/python scripts/fuzz_quad_union.py --sets 20000

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: install
	$(BIN)/python bench/run_all.py

openapi: install
	$(BIN)/python -m service.api.openapi_export > openapi/openapi.json

stop:
	-$(BIN)/benthic stop-db

clean: stop
	rm -rf $(VENV) .benthic report

# Docker (docker/): images without Docker Hub, the suite against the dockerized PostGIS.
.PHONY: docker-images docker-up docker-down test-docker

docker-images:
	bash scripts/bootstrap-venv.sh $(VENV)
	bash docker/build-images.sh

docker-up: docker-images
	bash -c '. docker/lib.sh && ensure_secret && compose_cmd && "$${COMPOSE[@]}" up -d'

docker-down:
	bash -c '. docker/lib.sh && compose_cmd && "$${COMPOSE[@]}" down'

test-docker: install
	bash docker/test-docker.sh
