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

# ... and, where Chromium is installed, a 3D snapshot of Scenario 3 by the viewer (docs/viewer.md)
demo: $(VENV)/.installed-test
	$(VENV)/bin/cocoa-db demo
	@if command -v chromium >/dev/null 2>&1; then \
	  $(VENV)/bin/cocoa-db view --db demo-out/db --object knife --base-placement --navigate placement --at 0.5 \
	    --screenshot demo-out/mobile_3d.png --camera 4.0,-2.0,6.5:4.2,2.4,0.0 --size 960x720; \
	else echo "no Chromium: no 3D snapshot (Debian: apt-get install chromium)"; fi

test: $(VENV)/.installed-test
	$(VENV)/bin/pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
