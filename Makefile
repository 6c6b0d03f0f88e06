# The two commands: `make demo` and `make test`. Both set up .venv, build the extension in
# release mode and run; both are idempotent and need nothing installed by hand.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
DEMO_OUT ?= runs/demo
# pip (and maturin's install of the dependencies) takes the versions of the published results
export PIP_CONSTRAINT := $(CURDIR)/constraints.txt

.PHONY: demo test setup build rust-test rust-lint py-test lint docs bench clean

demo: build
	$(VENV)/bin/tactinsert reproduce --quick --out $(DEMO_OUT)

test: build rust-lint rust-test lint py-test docs

# .venv with pip and maturin; the package's own dependencies come from pyproject.toml.
$(VENV)/.stamp-venv:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet "maturin>=1.7,<2"
	touch $@

setup: $(VENV)/.stamp-venv

# Release build of tactinsert._native, installed in .venv with the runtime and test dependencies
# and the ray extra (its tests run in make test).
build: setup
	$(VENV)/bin/maturin develop --release --extras test,ray
	$(PY) -c "import tactinsert._native"

rust-lint:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings

rust-test:
	cargo test --workspace

lint: setup
	$(VENV)/bin/ruff check python tests benches
	$(VENV)/bin/ruff format --check python tests benches

py-test: build
	$(PY) -m pytest -q -n 2 --dist loadgroup tests

# The API reference, from the docstrings, into target/apidocs/ (index.html). Warnings are errors,
# so a docstring pdoc cannot render fails; tests/test_docs.py checks the cross-references.
docs: build
	rm -rf target/apidocs
	$(PY) -W error -m pdoc --docformat markdown -o target/apidocs $$($(PY) -c \
	  "import pkgutil, tactinsert; print(' '.join('tactinsert.' + m.name \
	  for m in pkgutil.iter_modules(tactinsert.__path__) if not m.name.startswith('_')))")
	@echo "API reference: target/apidocs/index.html"

bench: build
	cargo bench --workspace
	for b in benches/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	cargo clean
	rm -rf $(VENV) runs
