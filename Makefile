# PACA: the two set-up commands are `make demo` and `make test`; both set up first.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test lint demo bench soak train-toy settings-doc openapi wheels gpu-check clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/system-packages.sh
	bash scripts/system-packages.sh
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,ray,sim]'
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .

# Two workers, one torch thread each (tests/conftest.py): one per core of a two-core machine. Whole files go
# to one worker, so a module's servers and fixtures start once.
test: setup lint
	$(BIN)/pytest -q -n 2 --dist loadfile

demo: setup
	$(BIN)/paca demo --out out/demo

# Trains the embedded `toy` model from scratch into models/toy (about 80 minutes on two CPU cores).
train-toy: setup
	$(BIN)/paca train-toy --out models/toy

bench: setup
	$(BIN)/python bench/capture.py
	$(BIN)/python bench/matching.py --markdown
	$(BIN)/python bench/e2e.py
	$(BIN)/python bench/frames.py
	$(BIN)/python bench/serving.py
	$(BIN)/python bench/toy.py --markdown
	$(BIN)/python bench/physics.py --markdown
	$(BIN)/python bench/paper.py --markdown

# Four robots, a hostile client and services killed on a schedule, for 10 minutes (bench/RESULTS.md, Soak).
soak: setup
	$(BIN)/python bench/soak.py --minutes 10

# Every service's OpenAPI document in out/openapi/, and a Markdown digest of its /v1 fields (docs/http.md).
openapi: setup
	$(BIN)/python scripts/openapi.py --markdown out/openapi/http.md

# wheels/: every dependency of .venv but torch (and its CUDA wheels), pinned, for a GPU machine without network
# (docs/deploy.md, "The GPU check"). For another Python or platform there, pass pip's own flags, e.g.
# make wheels WHEELS_FLAGS="--python-version 3.11 --platform manylinux2014_x86_64".
wheels: setup
	mkdir -p wheels
	$(BIN)/pip freeze --exclude-editable | grep -v -E '^(torch|triton|nvidia-[a-z0-9-]+)==' > wheels/requirements.txt
	$(BIN)/pip download --quiet --no-deps --only-binary=:all: -d wheels -r wheels/requirements.txt $(WHEELS_FLAGS)

# Every GPU test and benchmark on a CUDA machine with torch installed, from wheels/, in 8 minutes: one report,
# out/gpu-check/report.md. `bash bench/gpu.sh --dry-run` runs the same steps on a CPU (CUDA ones skipped).
gpu-check:
	bash bench/gpu.sh

# docs/settings.md from the settings classes (tests/test_settings_doc.py fails when it is stale).
settings-doc: setup
	$(BIN)/python scripts/settings_doc.py

clean:
	rm -rf out .pytest_cache
