# Two entry points for a newcomer: `make up` (run the service) and `make test` (run every test).
# Both set up what they need on a fresh machine first.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SYSSTAMP := $(VENV)/.system-packages
APT_PACKAGES := libegl1 libgl1 libgl1-mesa-dri espeak-ng libespeak-ng1 flite ffmpeg chromium nodejs
NODE_TOOLS := tools/node_modules/.installed

.PHONY: up test test-fast lint install system-packages clean openapi

up: install
	$(PY) -m service

test: install
	$(PY) -m pytest $(PYTEST_ARGS)

# The inner loop: no browser, no Redis or worker processes, no real clips, nothing slow.
test-fast: $(STAMP)
	PSFA_SHARED_DATA=/nonexistent $(PY) -m pytest -q -m "not slow and not browser and not integration" $(PYTEST_ARGS)

# ruff (rules in pyproject.toml) over the tree, mypy over psfa/, service/ and worker/.
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

install: $(SYSSTAMP) $(STAMP) $(NODE_TOOLS)

# System libraries: EGL/Mesa for offscreen rendering, espeak-ng and flite for synthetic speech, chromium for
# the dashboard tests, node (npm) for three.js and the glTF validator. Installed only when running as
# root and something is missing.
$(SYSSTAMP):
	@mkdir -p $(VENV)
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	  else echo "please install:$$missing (apt-get)"; fi; fi
	@touch $@

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	# mediapipe depends on the GUI build of opencv-contrib-python, which shares the cv2/ folder with
	# the headless build and needs libGL; reinstalling the headless build over it makes cv2 headless.
	$(PY) -m pip install -q --force-reinstall --no-deps opencv-contrib-python-headless==4.11.0.86
	$(PY) -m pip check
	@touch $@

# npm packages (tools/package.json): three.js, served by the dashboard's 3D pages (no CDN, no build
# step), and the Khronos glTF validator used by the export tests.
$(NODE_TOOLS): tools/package.json
	cd tools && npm install --no-audit --no-fund --silent
	@touch $@

openapi: install
	$(PY) -m service.openapi_dump openapi/openapi.json

clean:
	rm -rf $(VENV) tools/node_modules
