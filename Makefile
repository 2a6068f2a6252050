# emns-console — every target installs what it needs into .venv first.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench venv chromium foxglove-client clean fuzz soak

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY)"; exit 1; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# Debian's Chromium for the browser tests (Playwright uses executablePath=/usr/bin/chromium).
chromium:
	@if [ ! -x /usr/bin/chromium ]; then \
	  if [ "$$(id -u)" = "0" ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	  else sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; fi; \
	fi

# Foxglove's own WebSocket client (npm @foxglove/ws-protocol, run with Node) for the Foxglove test.
FOXGLOVE_CLIENT := tests/server/foxglove_client
foxglove-client: $(FOXGLOVE_CLIENT)/node_modules/.package-lock.json
$(FOXGLOVE_CLIENT)/node_modules/.package-lock.json: $(FOXGLOVE_CLIENT)/package-lock.json
	@command -v npm >/dev/null 2>&1 || { echo "need Node.js and npm for the Foxglove client test"; exit 1; }
	npm ci --prefix $(FOXGLOVE_CLIENT) --no-audit --no-fund --loglevel=error

run: $(STAMP)
	$(BIN)/emns serve

test: $(STAMP) chromium foxglove-client
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check control server tests benchmarks scripts examples

# Benchmarks (benchmarks/, not in the wheel); e.g. `make bench ONLY="runtime server" DURATION_S=20`.
ONLY ?=
DURATION_S ?=
bench: $(STAMP)
	$(BIN)/emns bench --out bench.json $(if $(ONLY),--only $(ONLY)) $(if $(DURATION_S),--duration-s $(DURATION_S))

# Longer API fuzzing than the bounded run in `make test` (examples per operation, mode and caller).
FUZZ_EXAMPLES ?= 60
fuzz: $(STAMP)
	FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/python -m pytest -q -s --timeout=3600 tests/reliability/test_fuzz_api.py

# Soak (not in CI): SOAK_S seconds of clients, trials and claim hand-overs; memory, overruns, leaks.
SOAK_S ?= 600
soak: $(STAMP)
	mkdir -p runs && $(BIN)/python scripts/soak.py --duration-s $(SOAK_S) --out runs/soak.json

clean:
	rm -rf $(VENV) .pytest_cache
