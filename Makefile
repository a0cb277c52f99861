# The two commands of the README. Each creates .venv when it is missing or
# older than pyproject.toml, then runs.
PY := .venv/bin/python
STAMP := .venv/.installed

# MuJoCo renders the camera's frames offscreen through EGL with Mesa's software
# renderer (no GPU, no display). As root, `make test` installs Debian's packages for it
# when they are missing; otherwise it says which to install.
GL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1

.PHONY: demo test mutation clean gl

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg .venv/bin/tubeherd demo --out out/demo

gl:
	@if ldconfig -p | grep -q libEGL_mesa.so.0 && ldconfig -p | grep -q libOpenGL.so.0 \
	    && ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	        --no-install-recommends $(GL_PACKAGES); \
	else echo "make: rendering the camera needs EGL: sudo apt-get install $(GL_PACKAGES)" >&2; fi

# The suite runs on TEST_WORKERS processes (pytest-xdist; 2 = the CI machine's cores),
# then the realtime tests (the live stack against the wall clock) alone, so that their
# controller and stand-in have the cores to themselves.
TEST_WORKERS ?= 2
TEST_ENV = MPLBACKEND=Agg OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1

test: $(STAMP) gl
	.venv/bin/ruff check src tests examples tools
	.venv/bin/ruff format --check src tests examples tools
	$(TEST_ENV) $(PY) -m pytest -q -n $(TEST_WORKERS) -m "not realtime"
	$(TEST_ENV) $(PY) -m pytest -q -m realtime

# Mutation testing of the fallback chain, the supervisor, the avoidance methods and the
# completion tests (tools/mutation.py); not part of `make test`.
mutation: $(STAMP)
	$(PY) -m pip show mutmut >/dev/null 2>&1 || $(PY) -m pip install --quiet -e '.[test,mutation]'
	$(PY) tools/mutation.py

clean:
	rm -rf .venv out mutants
