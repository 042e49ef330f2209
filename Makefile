# Two entry points for a fresh machine: `make run` (the main job) and `make test`.
# Both create .venv and install the project into it on first use.
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

.PHONY: run test install
install: $(STAMP)

run: $(STAMP)
	$(BIN)/poricov run --out runs/default

test: $(STAMP)
	$(BIN)/python -m pytest -q
