# The two first commands on a fresh machine: `make demo` (the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv browser test demo serve ui bench clean-venv

venv: $(STAMP)

# torch is pinned to the CPU wheel that lies on this machine's disk; any other spec pulls a CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	$(BIN)/python -m atp.warm_kernels
	touch $(STAMP)

# The page's tests drive Debian's Chromium headless through chromedriver (no browser download of its
# own); installed here when missing (CI runs as root with apt reachable).
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
		echo "installing chromium and chromium-driver (the page's browser tests)"; \
		apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver; \
	fi

test: venv browser
	$(BIN)/python -m pytest -q

# The main job, end to end: starts the service with the bundled model (embedded, peer mode, loopback)
# and the simulated arm, plans for the paper's goal with every discrete code, prints each plan's goal
# error, executes each plan on the simulator and writes PNGs and a report into demo_out/.
demo: venv
	$(BIN)/python -m atp_sim.demo --out-dir demo_out

# The service alone, in the foreground (Ctrl-C stops it): embedded peer mode, the bundled model store.
serve: venv
	$(BIN)/atp-service up

# The latent tuning page, in the foreground: http://localhost:8080/ (needs the service, e.g. `make serve`).
ui: venv
	$(BIN)/atp-ui up

BENCH_STAMP := $(VENV)/.installed-bench

# The benchmarks' extra (movement-primitives for the DMP and ProMP baselines), not a runtime dependency.
$(BENCH_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[bench]'
	touch $(BENCH_STAMP)

bench: venv browser $(BENCH_STAMP)
	$(BIN)/python -m bench.bench_training --out bench/results/training.json
	$(BIN)/python -m bench.bench_projection --out bench/results/projection.json
	$(BIN)/python -m bench.bench_service --out bench/results/service.json
	$(BIN)/python -m bench.bench_sim --out bench/results/sim.json
	$(BIN)/python -m bench.bench_cell --out bench/results/cell.json
	$(BIN)/python -m bench.bench_ui --out bench/results/ui.json
	$(BIN)/python -m bench.bench_obstacles --out bench/results/obstacles.json
	$(BIN)/python -m bench.generalization --out bench/results/generalization.json --figure docs/generalization.png
	$(BIN)/python -m bench.report

clean-venv:
	rm -rf $(VENV)
