# The two commands of the README. Each creates .venv when it is missing or
# older than pyproject.toml, then runs.
PY := .venv/bin/python
STAMP := .venv/.installed

.PHONY: demo test clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg .venv/bin/tubeherd demo --out out/demo

test: $(STAMP)
	.venv/bin/ruff check src tests examples
	.venv/bin/ruff format --check src tests examples
	MPLBACKEND=Agg OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(PY) -m pytest -q

clean:
	rm -rf .venv out
