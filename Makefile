# make test | make demo | make bench | make eval -- each sets itself up in .venv from a bare python3.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

EVAL_DATA ?= ../shared/data

.PHONY: test demo bench eval clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# pytest exits 5 when it collects no tests: that is a failure, not a pass
test: $(STAMP)
	$(BIN)/python -m pytest; status=$$?; \
	if [ $$status -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; \
	exit $$status

demo: $(STAMP)
	$(BIN)/kfm demo

bench: $(STAMP)
	$(BIN)/python tests/benchmarks/run.py
	$(BIN)/python tests/benchmarks/live.py

# every selector on every shared clip at 5% keyframes, the table and examples/evaluation.png
eval: $(STAMP)
	$(BIN)/kfm evaluate $(EVAL_DATA) --ratio 0.05 --json evaluation.json --plot examples/evaluation.png

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
