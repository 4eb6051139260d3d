# formup: `make demo` and `make test` build .venv when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint layering pytest bench fuzz clean tmux

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,plot]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/formup demo

test: $(STAMP) lint layering pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

layering: $(STAMP)
	$(BIN)/lint-imports

# the dashboard's live test drives a real terminal under tmux (a Debian package)
tmux:
	command -v tmux >/dev/null || (apt-get update -qq && apt-get install -y -qq tmux)

pytest: $(STAMP) tmux
	$(BIN)/python -m pytest -n 2 --dist loadgroup

bench: $(STAMP)
	$(BIN)/python -m bench

# 10^6 random and mutated MAVLink datagrams at a link and at vehiclesim (issue 16), seed 16
fuzz: $(STAMP)
	$(BIN)/python -m bench.fuzz_links --datagrams 1000000 --seed 16 --time-limit 900

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
