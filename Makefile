# The two quick-start commands, and the rest. Every target bootstraps .venv first.
.PHONY: sim test faults bench lint schemas keys clean

VENV := .venv/bin

sim: .venv/.magellan-lock
	$(VENV)/magellan sim $(ARGS)

test: .venv/.magellan-lock
	$(VENV)/python -m pytest $(ARGS)

# the fault, fuzz and load tests in their full form (every service, both signals, 10x the examples, atheris)
faults: .venv/.magellan-lock
	MAGELLAN_FAULTS=full $(VENV)/python -m pytest tests/faults -s $(ARGS)

bench: .venv/.magellan-lock
	$(VENV)/python tests/bench/bench_runtime.py $(ARGS)
	$(VENV)/python tests/bench/bench_simulator.py $(ARGS)
	$(VENV)/python tests/bench/bench_localization.py $(ARGS)
	$(VENV)/python tests/bench/bench_planner.py $(ARGS)
	$(VENV)/python tests/bench/bench_motion.py $(ARGS)
	$(VENV)/python tests/bench/bench_vision.py $(ARGS)
	$(VENV)/python tests/bench/bench_main.py $(ARGS)

lint: .venv/.magellan-lock
	$(VENV)/ruff check . && $(VENV)/ruff format --check . && $(VENV)/mypy .

schemas: .venv/.magellan-lock
	$(VENV)/magellan schemas export schemas/json

keys: .venv/.magellan-lock
	$(VENV)/magellan keys

.venv/.magellan-lock: uv.lock pyproject.toml scripts/bootstrap
	scripts/bootstrap

clean:
	rm -rf .venv .tools .pytest_cache .mypy_cache .ruff_cache
