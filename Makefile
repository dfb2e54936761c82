# The two commands of the README. Each creates .venv (python3 -m venv) and installs the
# package when it is missing or older than pyproject.toml, then runs.
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= runs/demo

.PHONY: demo test models bench clean

$(PY):
	python3 -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test,sweep]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/emrm demo --out $(OUT)

test: $(VENV)/.installed-test
	$(PY) -m pytest -q

models: $(VENV)/.installed
	$(VENV)/bin/emrm models --write

# Every benchmark, at its defaults (several minutes); each prints ratios against a
# baseline measured in the same run and writes runs/bench/*.json.
bench: $(VENV)/.installed-test
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf runs .pytest_cache
