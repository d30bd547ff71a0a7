# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip

.PHONY: demo test clean

$(VENV)/bin/activate:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

# Reinstall only when the package description changes (the install is editable).
$(VENV)/.installed-test: pyproject.toml $(VENV)/bin/activate
	$(PIP) install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.installed-test
	$(VENV)/bin/cocoa-db demo

test: $(VENV)/.installed-test
	$(VENV)/bin/pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
