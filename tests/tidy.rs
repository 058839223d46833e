//! The house's invariants the compiler does not check (ARCHITECTURE.md): the algorithm
//! crates know no outside world. Their manifests may name only pure-computation crates
//! (numerics, seeded randomness, plain-value serialisation, typed errors) and each other,
//! and their sources never reach for the clock, the file system or the network. The
//! shells that do own the outside world are held by `clippy.toml`'s `disallowed-methods`.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::{Path, PathBuf};

/// Crates that hold algorithms: pure, deterministic functions of plain values.
/// `mission` is the flight's brain: it never depends on the simulator (`skyframe-sim`,
/// the world), which the pure-dependency rule below refuses like any I/O crate.
const ALGORITHM_CRATES: &[&str] = &[
    "composition",
    "gp",
    "pso",
    "viewpoint",
    "control",
    "mission",
];

/// What an algorithm crate may depend on besides the other algorithm crates.
const PURE_DEPENDENCIES: &[&str] = &[
    "clarabel",
    "faer",
    "libm",
    "nalgebra",
    "pulp",
    "rand",
    "rand_chacha",
    "rand_distr",
    "serde",
    "statrs",
    "thiserror",
    "toml",
];

/// Message types: plain data, unless the shared-memory derive is switched on.
const MESSAGES: &str = "skyframe-msgs";
const MESSAGES_IO_FEATURE: &str = "zero-copy";

/// Source text an algorithm crate must not contain: the wall clock, the file system, the
/// network, threads' sleep.
const FORBIDDEN_SOURCE: &[&str] = &[
    "Instant::now",
    "SystemTime::now",
    "std::fs",
    "std::net",
    "thread::sleep",
    "std::env::var",
];

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn manifest(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every dependency table of a manifest that builds into the library: `[dependencies]`
/// and `[target.*.dependencies]` (dev- and build-dependencies do not ship).
fn dependency_tables(manifest: &toml::Table) -> Vec<&toml::Table> {
    let mut tables = Vec::new();
    if let Some(t) = manifest.get("dependencies").and_then(|d| d.as_table()) {
        tables.push(t);
    }
    if let Some(targets) = manifest.get("target").and_then(|t| t.as_table()) {
        for target in targets.values() {
            if let Some(t) = target.get("dependencies").and_then(|d| d.as_table()) {
                tables.push(t);
            }
        }
    }
    tables
}

/// The violations of one algorithm crate's manifest.
fn manifest_violations(name: &str, manifest: &toml::Table) -> Vec<String> {
    let algorithm = |dep: &str| {
        dep.strip_prefix("skyframe-")
            .is_some_and(|d| ALGORITHM_CRATES.contains(&d))
    };
    let mut violations = Vec::new();
    for table in dependency_tables(manifest) {
        for (dep, spec) in table {
            if dep == MESSAGES {
                let features = spec
                    .get("features")
                    .and_then(|f| f.as_array())
                    .map(|f| f.iter().filter_map(|v| v.as_str()).collect::<Vec<_>>())
                    .unwrap_or_default();
                if features.contains(&MESSAGES_IO_FEATURE) {
                    violations.push(format!(
                        "{name}: {MESSAGES} with feature {MESSAGES_IO_FEATURE:?} (iceoryx2)"
                    ));
                }
            } else if !(PURE_DEPENDENCIES.contains(&dep.as_str()) || algorithm(dep)) {
                violations.push(format!(
                    "{name}: depends on {dep:?}, which is not a pure-computation crate \
                     (tests/tidy.rs PURE_DEPENDENCIES)"
                ));
            }
        }
    }
    violations
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The violations in one source file's text (unit-test modules included: they run in
/// the same deterministic world).
fn source_violations(path: &Path, text: &str) -> Vec<String> {
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim_start().starts_with("//"))
        .flat_map(|(i, line)| {
            FORBIDDEN_SOURCE
                .iter()
                .filter(move |f| line.contains(*f))
                .map(move |f| format!("{}:{}: {f}", path.display(), i + 1))
        })
        .collect()
}

#[test]
fn algorithm_crates_depend_only_on_pure_crates() {
    let root = workspace();
    let mut violations = Vec::new();
    for name in ALGORITHM_CRATES {
        let path = root.join("crates").join(name).join("Cargo.toml");
        violations.extend(manifest_violations(name, &manifest(&path)));
    }
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

#[test]
fn algorithm_sources_use_no_clock_file_or_network() {
    let root = workspace();
    let mut files = Vec::new();
    for name in ALGORITHM_CRATES {
        rust_files(&root.join("crates").join(name).join("src"), &mut files);
    }
    assert!(files.len() > 20, "found only {} files", files.len());
    let violations: Vec<String> = files
        .iter()
        .flat_map(|f| {
            let text =
                std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            source_violations(f, &text)
        })
        .collect();
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

/// A file a person can read in one sitting; longer ones are split by phase.
const MAX_PRODUCTION_LINES: usize = 1_000;

/// Whether a source file is a test module (`tests.rs`, `*_tests.rs`) rather than
/// production code.
fn is_test_file(path: &Path) -> bool {
    path.file_stem()
        .and_then(|s| s.to_str())
        .is_some_and(|s| s == "tests" || s.ends_with("_tests"))
}

#[test]
fn production_files_stay_under_a_thousand_lines() {
    let root = workspace();
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    let crates = std::fs::read_dir(root.join("crates")).unwrap();
    let mut crate_dirs: Vec<PathBuf> = crates.flatten().map(|e| e.path().join("src")).collect();
    crate_dirs.sort();
    for dir in crate_dirs {
        rust_files(&dir, &mut files);
    }
    assert!(files.len() > 100, "found only {} files", files.len());
    let long: Vec<String> = files
        .iter()
        .filter(|f| !is_test_file(f))
        .filter_map(|f| {
            let lines = std::fs::read_to_string(f).unwrap().lines().count();
            (lines > MAX_PRODUCTION_LINES).then(|| format!("{}: {lines} lines", f.display()))
        })
        .collect();
    assert!(long.is_empty(), "split by phase:\n{}", long.join("\n"));
}

#[test]
fn the_checks_catch_what_they_are_for() {
    let bad: toml::Table = r#"
        [dependencies]
        nalgebra = "0.35"
        tokio = "1"
        skyframe-sim.workspace = true
        skyframe-msgs = { workspace = true, features = ["zero-copy"] }
        [target.'cfg(unix)'.dependencies]
        mcap = "0.24"
    "#
    .parse()
    .unwrap();
    let found = manifest_violations("example", &bad);
    assert_eq!(found.len(), 4, "{found:?}");
    assert!(found.iter().any(|v| v.contains("tokio")));
    assert!(found.iter().any(|v| v.contains("skyframe-sim")));
    assert!(found.iter().any(|v| v.contains("mcap")));
    assert!(found.iter().any(|v| v.contains("zero-copy")));
    let text = "let t = std::time::Instant::now();\n// std::fs in a comment is fine\nstd::fs::write(p, b)?;";
    let found = source_violations(Path::new("x.rs"), text);
    assert_eq!(found, ["x.rs:1: Instant::now", "x.rs:3: std::fs"]);
    assert!(is_test_file(Path::new("crates/a/src/vo/tests.rs")));
    assert!(is_test_file(Path::new("crates/a/src/mpc_fast_tests.rs")));
    assert!(!is_test_file(Path::new("crates/a/src/testsuite.rs")));
}
