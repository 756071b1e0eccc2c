# Every target sets itself up on a fresh machine: .venv is created when missing
# and the package is (re)installed with its dev extras when pyproject.toml changes.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax

.PHONY: setup test lint reproduce figures bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks scripts examples

test: lint
	$(BIN)/python -m pytest -n auto --dist loadfile

reproduce: $(STAMP)
	$(BIN)/actionspace reproduce --quick --out results

figures: reproduce
	mkdir -p docs
	cp results/linreg-d*-faithful.png docs/
	$(BIN)/actionspace run mnist --seeds 3 --budget 200000 --out results/mnist-accept --quiet
	cp results/mnist-accept/mnist.png docs/mnist-faithful-3seeds.png
	$(BIN)/actionspace run lqr --out results/lqr-faithful --quiet
	cp results/lqr-faithful/lqr.png docs/lqr-faithful.png
	cp results/lqr-faithful/lqr-cost-H40.png docs/lqr-cost-H40-faithful.png
	$(BIN)/actionspace run lqr --protocol corrected --out results/lqr-corrected --quiet
	cp results/lqr-corrected/lqr.png docs/lqr-corrected.png
	$(BIN)/actionspace run regret --out results/regret-full --quiet
	cp results/regret-full/regret-vs-T.png docs/regret-vs-T.png
	cp results/regret-full/rounds-vs-d.png docs/rounds-vs-d.png
	$(BIN)/actionspace run estimator-norms --out results/estimator-norms-full --quiet
	cp results/estimator-norms-full/estimator-norms.png docs/estimator-norms.png
	$(BIN)/actionspace run linreg-dims --out results/linreg-dims-full --quiet
	cp results/linreg-dims-full/linreg-dims.png docs/linreg-dims.png

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_linreg.py --out benchmarks/latest.csv
	$(BIN)/python benchmarks/bench_mnist.py --out benchmarks/mnist_latest.csv
	$(BIN)/python benchmarks/bench_lqr.py --out benchmarks/lqr_latest.csv
	$(BIN)/python benchmarks/bench_tune.py --out benchmarks/tune_latest.csv
	$(BIN)/python benchmarks/bench_gym.py --out benchmarks/gym_latest.csv
	$(BIN)/python benchmarks/bench_mujoco.py --scaling 4 --out benchmarks/mujoco_latest.csv

clean:
	rm -rf results .pytest_cache .ruff_cache .cache
