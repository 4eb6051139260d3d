# formup: `make demo` and `make test` build .venv when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint layering pytest bench fuzz clean tmux sitl-demo sitl-compare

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
	$(BIN)/mypy

layering: $(STAMP)
	$(BIN)/lint-imports

# the dashboard's live test drives a real terminal under tmux (a Debian package)
tmux:
	command -v tmux >/dev/null || (apt-get update -qq && apt-get install -y -qq tmux)

# Two lanes at once. The real-time lane (markers realtime and sitl: the wall-clock flights against
# vehiclesim, then the PX4 and ArduPilot SITL flights, found in ../shared or through
# FORMUP_PX4_SITL / FORMUP_ARDUPILOT_SITL) flies one flight at a time at normal priority; the
# sim-time lane (everything else, on two workers) runs at nice $(SIM_NICE), so it takes the CPU the
# flights leave and never starves them (its tests run on sim time or have no timing). The
# real-time lane's output follows the sim-time lane's; either failing fails the target.
SIM_NICE ?= 10
SIM_WORKERS ?= 3
REALTIME_LOG := $(VENV)/realtime-lane.log
pytest: $(STAMP) tmux
	@$(BIN)/python -m pytest --durations=12 -m "realtime or (sitl and not sitl_compare)" >$(REALTIME_LOG) 2>&1 & rt=$$!; \
	trap 'kill $$rt 2>/dev/null' INT TERM; \
	nice -n $(SIM_NICE) $(BIN)/python -m pytest --durations=25 -n $(SIM_WORKERS) --dist loadgroup -m "not realtime and not sitl"; sim=$$?; \
	wait $$rt; rtrc=$$?; echo "--- real-time lane (pytest -m 'realtime or sitl'): exit $$rtrc"; \
	cat $(REALTIME_LOG); test $$sim -eq 0 && test $$rtrc -eq 0

# vehiclesim against the SITLs on the same mission, figure by figure (issue 13's 30 % criterion;
# about 8 minutes of real-time flights, so not in `make test`)
sitl-compare: $(STAMP)
	$(BIN)/python -m pytest -m sitl_compare -s

bench: $(STAMP)
	$(BIN)/python -m bench

# 10^6 random and mutated MAVLink datagrams at a link and at vehiclesim (issue 16), seed 16
fuzz: $(STAMP)
	$(BIN)/python -m bench.fuzz_links --datagrams 1000000 --seed 16 --time-limit 900

# the demo against 3 real SITL autopilots instead of vehiclesim: AUTOPILOT=px4 (../shared/px4-sitl
# or $$FORMUP_PX4_SITL) or AUTOPILOT=ardupilot (../shared/ardupilot-sitl or $$FORMUP_ARDUPILOT_SITL);
# they run in .sitl/ and are stopped at the end (docs/real-autopilots.md says how to build them)
AUTOPILOT ?= px4
SITL_VAR := FORMUP_$(shell echo $(AUTOPILOT) | tr a-z A-Z)_SITL
sitl-demo: $(STAMP)
	@case "$(AUTOPILOT)" in px4|ardupilot) ;; *) echo "AUTOPILOT must be px4 or ardupilot"; exit 2;; esac; \
	d="$${$(SITL_VAR):-../shared/$(AUTOPILOT)-sitl}"; \
	test -x "$$d/start.sh" || { echo "no $(AUTOPILOT) SITL in $$d: set $(SITL_VAR) to a directory with start.sh"; exit 2; }; \
	UDP_BASE=14540 "$$d/start.sh" 3 .sitl/$(AUTOPILOT) >/dev/null && trap '"$$d/stop.sh" .sitl/$(AUTOPILOT) >/dev/null' EXIT; \
	$(BIN)/formup run --swarm configs/swarms/paper-triangle-$(AUTOPILOT).toml --mission configs/missions/paper.toml

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
