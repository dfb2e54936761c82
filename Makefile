# The two commands of the README. Each creates .venv (python3 -m venv) and installs the
# package when it is missing or older than pyproject.toml, then runs.
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= runs/demo

.PHONY: demo test models bench notebooks lab report clean

$(PY):
	python3 -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $@

# with the fast extra, numba compiles the numeric cores once into its cache (emrm warm,
# about 30 s on 2 cores), so that no run or test worker waits for it
$(VENV)/.installed-test: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test,sweep,ompl,fast]'
	$(VENV)/bin/emrm warm
	touch $@ $(VENV)/.installed

$(VENV)/.installed-notebooks: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[notebooks,test,sweep,ompl,fast]'
	$(VENV)/bin/emrm warm
	touch $@ $(VENV)/.installed $(VENV)/.installed-test

demo: $(VENV)/.installed
	$(VENV)/bin/emrm demo --out $(OUT)

# the suite on every core (pytest-xdist); TEST_WORKERS=0 runs it in this one process
TEST_WORKERS ?= auto
test: $(VENV)/.installed-test
	$(PY) -m pytest -q -n $(TEST_WORKERS)

models: $(VENV)/.installed
	$(VENV)/bin/emrm models --write

# Every benchmark, at its defaults (several minutes); each prints ratios against a
# baseline measured in the same run and writes runs/bench/*.json.
bench: $(VENV)/.installed-test
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# Every experiment behind a verdict on the dissertation at its documented size (about 5
# minutes on 2 cores): runs/report/report.html, and docs/findings.json, which the README's
# findings table must match (tests/test_report.py).
report: $(VENV)/.installed-test
	$(VENV)/bin/emrm report --out runs/report --findings docs/findings.json

# Execute every notebook with its full parameters and store the outputs in place
# (about 3 minutes on 2 cores); NB=06 runs only the ones whose names start so.
notebooks: $(VENV)/.installed-notebooks
	$(PY) notebooks/execute.py $(NB)

# JupyterLab on this machine only (127.0.0.1) with its token, the notebooks folder open;
# it prints its URL. As root (a container's usual user) JupyterLab wants --allow-root.
USER_ID ?= $(shell id -u)
LAB_ROOT_FLAG := $(if $(filter 0,$(USER_ID)),--allow-root,)
lab: $(VENV)/.installed-notebooks
	$(VENV)/bin/jupyter lab --ip=127.0.0.1 --no-browser --notebook-dir=notebooks $(LAB_ROOT_FLAG)

clean:
	rm -rf runs .pytest_cache
