# Common tasks. `just` is optional: every recipe is a plain cargo command.

# The README's main command: generate a small dataset, track it, print scores.
demo:
    cargo run --release -p mot -- demo

# The README's test command (what CI runs after fmt and clippy).
test:
    cargo test --workspace

# Everything CI does.
ci:
    .ci/run

fmt:
    cargo fmt --all

lint:
    cargo clippy --workspace --all-targets -- -D warnings

# Generate a dataset: just gen /tmp/ds 20 1
gen out scenes="20" seed="1":
    cargo run --release -p motfront-gen -- generate --out {{out}} --scenes {{scenes}} --seed {{seed}}

inspect path:
    cargo run --release -p mot -- inspect {{path}}

bench:
    cargo bench --workspace

doc:
    RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

# docs/results.md's tables on a test dataset: just results /work/data/test /tmp/res
results data out:
    cargo build --release -p mot
    tools/results.sh {{data}} {{out}}
