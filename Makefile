# Every target sets up its own virtual environment first; the CPU build of torch is pinned and
# installed before anything else can pull in a CUDA build.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
TORCH := torch==2.13.0

.PHONY: install demo test test-slow bench docs results-archive mutants clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e ".[test,ray]"
	touch $@

install: $(BIN)/.installed

demo: install
	$(BIN)/opcost demo

test: install
	$(BIN)/python -m pytest -m "not slow" -n 2

test-slow: install
	$(BIN)/python -m pytest -m slow -n 2

# The docs site, built in strict mode (a broken link or reference fails); the docs extra only here.
docs: install
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# The committed results and models, without the code's history (the models without their optimizer's moments).
results-archive: install
	$(BIN)/python benchmarks/results_archive.py

# Mutation testing of the wrapper, the two-stream algorithm, the callbacks and the resume path
# (pyproject.toml's [tool.mutmut]); about an hour on 2 cores, then the kill rate per module.
mutants: install
	$(BIN)/python -m pip install --quiet -e ".[mutation]"
	rm -rf mutants
	$(BIN)/mutmut run --max-children 2
	$(BIN)/python benchmarks/mutation_score.py

bench: install
	$(BIN)/python benchmarks/wrapper_overhead.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/encoder_savings.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache mutants site results.tar.gz
