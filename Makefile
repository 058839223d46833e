# The two commands of the README. Each installs what it needs first.
# A persistent target directory keeps rebuilds incremental across clones.
export CARGO_TARGET_DIR ?= $(HOME)/.cache/skyframe-target
CARGO ?= cargo

.PHONY: setup demo test bench lint

setup:
	./scripts/setup.sh

## The main job: a simulated photo mission (scripts/demo.sh).
demo: setup
	./scripts/demo.sh

## The whole test suite: unit, property and whole-system tests, and lint.
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) test --workspace --all-targets

## Criterion benches (release); figures land in target/criterion.
bench: setup
	$(CARGO) bench --workspace -- --warm-up-time 1 --measurement-time 3
