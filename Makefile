# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test test-slow lint bench clean venv

$(BIN)/python:
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found; set PY=/path/to/python3.11"; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Re-install only when the project metadata changed, so a second `make` is quick.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/parceldata demo --out $(DEMO_OUT)

test: $(STAMP)
	MPLBACKEND=Agg RERUN_ANALYTICS=0 $(BIN)/python -m pytest -q

test-slow: $(STAMP)
	MPLBACKEND=Agg RERUN_ANALYTICS=0 $(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check parceldata synth eval models tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/generate.py
	$(BIN)/python benchmarks/evaluate.py
	$(BIN)/python benchmarks/models.py

clean:
	rm -rf $(DEMO_OUT) build *.egg-info
