# Two commands on a new machine:  make demo  (plan a part on a local cluster, write out/)
# and  make test.
# Both create the environment themselves: uv from PyPI when missing, the locked dependencies,
# and the system library open3d needs.

UV := $(shell command -v uv 2>/dev/null || echo .tools/bin/uv)
OUT ?= out

.PHONY: setup demo test test-fast bench lint clean

.tools/bin/uv:
	python3 -m venv .tools
	.tools/bin/pip install --quiet uv

setup: $(if $(filter .tools/bin/uv,$(UV)),.tools/bin/uv)
	@sh scripts/ensure-system-deps.sh
	@sh scripts/sync-venv.sh $(UV)

# The main job on the embedded default: a local cluster (router, dispatcher, 2 segmenters,
# a viewpoint worker, a robot bridge with a simulated UR5e cell) on loopback plans the paper's
# hollow test cylinder, drives the cell through the plan, then shuts down.
demo: setup
	$(UV) run vantage run hollow_cylinder --segmenters 2 --out $(OUT)/plan.json --plot $(OUT)/plan.png \
		--audit-dir $(OUT)/audit --scene $(OUT)/scene.mcap \
		--execute --order tsp --images $(OUT)/images --execution $(OUT)/execution.json
	cp deploy/foxglove/vantage-layout.json $(OUT)/foxglove-layout.json

# Everything, serially: the unit tests, the real clusters (marker `cluster`) and the slow ones.
test: setup
	$(UV) run pytest -q

# While you work: the pure library and common/, without the slow and the cluster tests.
test-fast: setup
	$(UV) run pytest -q -m "not slow and not cluster" tests/core tests/common

bench: setup
	$(UV) run vantage bench --table2 --json $(OUT)/bench.json

# The linters, the type checker (its files are in pyproject) and the layer contracts.
lint: setup
	$(UV) run ruff check .
	$(UV) run ruff format --check .
	$(UV) run mypy
	$(UV) run lint-imports

clean:
	rm -rf $(OUT) .pytest_cache .ruff_cache .mypy_cache .import_linter_cache
