# Two entry points a fresh clone needs: `make demo` and `make test`.
# The robot extra (franky-sim, pylibfranka, ...) is part of the setup: `make test` runs a
# short deploy on franky-sim with a payload (tests/deploy/test_sim_server.py).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
RAY_STAMP := $(VENV)/.ray-installed

.PHONY: render-deps browser-deps bench-render setup demo test test-all lint format typecheck bench bench-collect bench-train bench-mpc bench-sensitivity bench-deploy bench-executors install-robot install-ray test-hardware clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,robot]'
	touch $(STAMP)

setup: $(STAMP)

# The Ray executor's extra: the tests run the process pool against a local Ray instance.
$(RAY_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[ray]'
	touch $(RAY_STAMP)

install-ray: $(RAY_STAMP)

# System libraries, installed with apt-get (as root) only when missing: Mesa's EGL for the
# offscreen rendering of rollout videos, Debian's Chromium for the report's browser test.
RENDER_PACKAGES := libegl1 libegl-mesa0
BROWSER_PACKAGES := chromium
define apt_install_missing
	@missing=""; for p in $(1); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then \
	    echo "make: install the system package(s)$$missing (apt-get install$$missing, as root)"; exit 1; fi; \
	  echo "make: apt-get install$$missing"; \
	  apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $$missing >/dev/null; \
	fi
endef

render-deps:
	$(call apt_install_missing,$(RENDER_PACKAGES))

browser-deps:
	$(call apt_install_missing,$(BROWSER_PACKAGES))

demo: $(STAMP) render-deps
	$(BIN)/cadelac demo

# CADELAC_REQUIRE_BROWSER: the report's Chromium test fails, not skips, without the browser.
test: $(RAY_STAMP) render-deps browser-deps
	CADELAC_REQUIRE_ROBOT=1 CADELAC_REQUIRE_BROWSER=1 $(BIN)/python -m pytest -n 2 -q

test-all: $(RAY_STAMP) render-deps browser-deps
	CADELAC_REQUIRE_BROWSER=1 $(BIN)/python -m pytest -n 2 -q -m ''

lint: $(STAMP)
	$(BIN)/ruff format --check cadelac cadelac_cli tests bench
	$(BIN)/ruff check cadelac cadelac_cli tests bench
	$(BIN)/mypy
	$(BIN)/lint-imports

format: $(STAMP)
	$(BIN)/ruff format cadelac cadelac_cli tests bench
	$(BIN)/ruff check --fix cadelac cadelac_cli tests bench

bench: bench-collect bench-train bench-mpc

bench-collect: $(STAMP)
	$(BIN)/python bench/bench_collect.py

bench-train: $(STAMP)
	$(BIN)/python bench/bench_train.py

bench-mpc: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python bench/bench_mpc.py

bench-sensitivity: $(STAMP)
	$(BIN)/python bench/bench_sensitivity.py

install-robot: $(STAMP)
	$(BIN)/pip install --quiet -e '.[robot]'

test-hardware: install-robot
	$(BIN)/python -m pytest -q -m hardware tests/deploy

bench-render: $(STAMP) render-deps
	$(BIN)/python bench/bench_render.py

bench-deploy: $(STAMP)
	$(BIN)/python bench/bench_deploy.py

bench-executors: $(RAY_STAMP)
	$(BIN)/python bench/bench_executors.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache .import_linter_cache
