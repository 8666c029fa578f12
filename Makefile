# seod — set-up is part of every target: a fresh machine needs only python3 (>= 3.11) and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: lock run test lint typecheck pytest bench models luts replay-ref screenshot wheel-check clean fuzz docs docs-results

UV := $(BIN)/uv
LOCK := lock/requirements.txt

# Installs come from the lock (issue 20): every dependency pinned with its hashes, for every platform
# and Python >= 3.11 (uv's universal resolution), then the project itself without dependencies. The wheel
# keeps pyproject's ranges. uv is bootstrapped into the venv by pip from its own hashes (lock/uv.txt).
$(UV): lock/uv.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps --require-hashes -r lock/uv.txt
	touch $(UV)

$(STAMP): $(UV) $(LOCK) pyproject.toml
	$(UV) pip sync --quiet --python $(BIN)/python --require-hashes $(LOCK)
	$(UV) pip install --quiet --python $(BIN)/python --no-deps --no-build-isolation -e .
	touch $(STAMP)

# Refresh the lock from pyproject: the runtime dependencies and every extra but `train` (torch, for
# `make models` only), plus lock/tools.in and uv itself. Needs the package index; review the diff.
LOCK_EXTRAS = $(shell $(PYTHON) -c "import tomllib; x = tomllib.load(open('pyproject.toml', 'rb'))['project'].get('optional-dependencies', {}); print(' '.join('--extra ' + k for k in sorted(x) if k != 'train'))")
LOCK_FLAGS := --universal --python-version 3.11 --fork-strategy fewest --generate-hashes --custom-compile-command 'make lock' --quiet
lock: $(UV)
	$(UV) pip compile $(LOCK_FLAGS) lock/uv.in -o lock/uv.txt
	$(UV) pip compile $(LOCK_FLAGS) $(LOCK_EXTRAS) pyproject.toml lock/tools.in lock/uv.in -o $(LOCK)
	! grep -qiE '^(torch|nvidia-)' $(LOCK) || { echo "make lock: torch in the lock"; exit 1; }

# The main job: seo-edge, seo-plant and seod across processes on loopback, one 100 m drive in real time.
run: $(STAMP)
	$(BIN)/seo-run --config config/default.yaml --out out

test: lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check seod drivers sim experiments tools tests bench models
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest -q

bench: $(STAMP)
	for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

luts: $(STAMP)
	$(BIN)/seo-lut build --config config/default.yaml --method path --out models/luts/path.npz --force
	$(BIN)/seo-lut build --config config/default.yaml --method lipschitz --out models/luts/lipschitz.npz --force
	$(BIN)/seo-lut build --config config/highway_env.yaml --method path --out models/luts/highway_path.npz --force
	$(BIN)/seo-lut build --config config/highway_env.yaml --method lipschitz --out models/luts/highway_lipschitz.npz --force

# The project's own ONNX models (detectors, neural policy), trained on simulator data with torch (CPU,
# the `train` extra; ~10 min on 2 cores). The .onnx files and their cards are committed.
models: $(STAMP)
	$(BIN)/pip install --quiet --disable-pip-version-check 'torch==2.13.0'
	$(BIN)/python -m models.training.train_detectors
	$(BIN)/python -m models.training.train_policy
	$(BIN)/python -m models.training.model_cards

# The replay reference (tests/data): a short recorded drive and seod's decisions on it. Re-run after
# changing the models, the table or the loop on purpose, and review the diff of the decisions.
replay-ref: $(STAMP)
	rm -rf tests/data/drive
	$(BIN)/seo-record --scenario tests/data/short_drive.yaml --out tests/data/drive --seed 5
	$(BIN)/seo-replay tests/data/drive --out tests/data/drive.decisions.jsonl --force

# Every table of figures in the README, written from the committed result files (issue 20): each generator
# replaces its marked block (<!-- NAME --> … <!-- /NAME -->) and names the file, command and date; the fleet
# picture is drawn from the sweep's rows. tests/test_docs.py checks that this leaves README.md unchanged.
DOCS_README ?= README.md
FLEET_PNG ?= docs/fleet_capacity.png
docs: $(STAMP)
	$(BIN)/python -m seod_experiments.worlds_table results/sim/results.json results/highway-env/results.json --readme $(DOCS_README)
	$(BIN)/python bench/can_auth.py --readme $(DOCS_README) --from bench/results/can_auth.json
	$(BIN)/python bench/results/runtime_cost_readme.py --readme $(DOCS_README) > /dev/null
	$(BIN)/python bench/results/churn_readme.py --readme $(DOCS_README)
	$(BIN)/python bench/results/benchmarks_readme.py --readme $(DOCS_README)
	$(BIN)/python -m seod_tools.readme_tables --readme $(DOCS_README) --png $(FLEET_PNG)

# Re-make the deterministic result files behind `make docs` (virtual time, seeded: ~1 min each on 2
# cores), each stored with its command and date; then `make docs`. tests/test_docs.py re-runs part of each.
docs-results: $(STAMP)
	$(BIN)/python -m seod_tools.readme_tables record --out bench/results/fleet_sweep.json -- $(BIN)/seo-eval fleet --vehicles 1 8 64 256 --edges 1 4 --duration-s 10 --drives 8 --seed 0 --json
	$(BIN)/python -m seod_tools.readme_tables record --out bench/results/sensor_gating.json -- $(BIN)/seo-eval sensor-gating --window 4 --tau-ms 20 --runs 5 --seed 0 --json

# The README's picture of the Rerun viewer: an in-process drive (straight_2), rendered headless in
# Debian's chromium (apt-get install chromium) — see tools/viewer_screenshot.py.
screenshot: $(STAMP)
	mkdir -p out
	$(BIN)/seod --config config/inprocess.yaml --no-offload --rrd out/screenshot.rrd --summary-json out/screenshot.json --force
	$(BIN)/python -m seod_tools.viewer_screenshot out/screenshot.rrd --out docs/viewer.png

# The product as a user gets it: build the wheel, install it into a fresh venv, run the commands from
# an empty directory (no checkout on the path). ~1 min and ~1 GB in $(WHEEL_CHECK); not part of `make test`.
WHEEL_CHECK ?= /tmp/seod-wheel-check
wheel-check: $(STAMP)
	rm -rf $(WHEEL_CHECK) && mkdir -p $(WHEEL_CHECK)/empty
	$(BIN)/pip wheel --quiet --disable-pip-version-check --no-deps -w $(WHEEL_CHECK)/dist .
	$(PYTHON) -m venv $(WHEEL_CHECK)/venv
	$(WHEEL_CHECK)/venv/bin/pip install --quiet --disable-pip-version-check $(WHEEL_CHECK)/dist/*.whl
	cd $(WHEEL_CHECK)/empty && sh $(CURDIR)/tools/wheel_check.sh $(WHEEL_CHECK)/venv/bin

clean:
	rm -rf $(VENV) out build *.egg-info .mypy_cache .ruff_cache .pytest_cache

# The long fuzz campaign (issue 13): ≥ 10^5 inputs per input boundary, counts per outcome; fails on any
# crash, hang or memory beyond its bound. A short campaign runs in make test (tests/test_fuzz_boundaries.py).
fuzz: $(STAMP)
	$(BIN)/python -m tests.fuzz --inputs 100000
