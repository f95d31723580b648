//! What tests share: how a test that cannot run here says so, and the external glTF validator (compiled
//! into the unit tests and, through `#[path]`, into the integration tests: one mechanism for both).
//!
//! ## Skips
//!
//! `cargo test` hides the output of passing tests, so a bare `eprintln!("SKIPPED")` reads as `ok`. A test
//! that needs something this machine may lack calls [`skip`] instead, which
//!
//! - appends one line `<need>\t<test>\t<why>` to the file named by `WIP_SKIP_LOG` (CI prints a summary of it:
//!   `N skipped: …`), and prints the reason on stderr;
//! - **fails** the test when `WIP_REQUIRE` (a comma-separated list of [`Need`] names, or `all`) names the
//!   need: CI lists what it installed, so a skip there is an error, not a silent pass.
//!
//! Only the absence of an optional dependency is a skip. An error after the dependency was found (a corrupt
//! archive, a crash of the ONNX Runtime child, a failed screenshot) is a test failure, never a skip.
#![allow(dead_code)] // each test binary uses only some of the needs

use std::io::Write;

/// Something a test needs that a fresh machine may not have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// The third-party archives and rigs in `../shared` (never committed into the project).
    SharedData,
    /// ONNX Runtime's shared library (`ORT_DYLIB_PATH` or Python's `onnxruntime` wheel).
    OnnxRuntime,
    /// A virtual X server (Xvfb) and a Vulkan driver (Mesa's lavapipe) for the screenshot test.
    Screenshot,
    /// The Khronos glTF validator (npm `gltf-validator`) for the files the CLI writes.
    GltfValidator,
    /// Multicast delivery on the loopback interface (containers often forbid it).
    Multicast,
}

impl Need {
    /// The name used in `WIP_REQUIRE` and in the skip log.
    pub fn name(self) -> &'static str {
        match self {
            Need::SharedData => "shared-data",
            Need::OnnxRuntime => "onnxruntime",
            Need::Screenshot => "screenshot",
            Need::GltfValidator => "gltf-validator",
            Need::Multicast => "multicast",
        }
    }

    /// Whether `WIP_REQUIRE` makes a skip for this need a failure.
    pub fn required(self) -> bool {
        std::env::var("WIP_REQUIRE").is_ok_and(|list| {
            list.split(',')
                .map(str::trim)
                .any(|n| n == "all" || n == self.name())
        })
    }
}

/// The running test's name: libtest names each test's thread after it (with `--test-threads=1` the thread
/// is `main`, and the name says so).
pub fn current_test() -> String {
    std::thread::current()
        .name()
        .unwrap_or("<unnamed test thread>")
        .to_string()
}

/// Records that `test` is skipped because `need` is missing (`why` says what exactly), or panics when the
/// environment requires `need`. The caller returns right after.
#[track_caller]
pub fn skip(need: Need, test: &str, why: &str) {
    let why = why.replace(['\n', '\t'], " ");
    if need.required() {
        panic!(
            "{test}: WIP_REQUIRE names `{}` but the test would be skipped: {why}",
            need.name()
        );
    }
    eprintln!("SKIPPED {test} (needs {}): {why}", need.name());
    if let Ok(path) = std::env::var("WIP_SKIP_LOG") {
        // One `write` of one line on an O_APPEND file: parallel tests and processes do not interleave.
        let line = format!("{}\t{test}\t{why}\n", need.name());
        let appended = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| f.write_all(line.as_bytes()));
        if let Err(e) = appended {
            panic!("{test}: cannot append to the skip log {path}: {e}");
        }
    }
}

/// Checks a `.glb` file with the Khronos glTF validator (an oracle independent of the `gltf` crate that
/// wrote and reads it): `WIP_GLTF_VALIDATOR` names the folder whose `node_modules` holds npm's
/// `gltf-validator` (CI installs it). Without it the check is skipped through [`skip`]. Panics with the
/// validator's report on any error.
#[track_caller]
pub fn validate_glb(test: &str, path: &std::path::Path) {
    let Some(dir) = std::env::var_os("WIP_GLTF_VALIDATOR") else {
        skip(
            Need::GltfValidator,
            test,
            &format!(
                "WIP_GLTF_VALIDATOR is unset; {} was not validated",
                path.display()
            ),
        );
        return;
    };
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/validate-gltf.js");
    let out = std::process::Command::new("node")
        .arg(&script)
        .arg(path)
        .env("NODE_PATH", std::path::Path::new(&dir).join("node_modules"))
        .output()
        .unwrap_or_else(|e| panic!("{test}: WIP_GLTF_VALIDATOR is set but `node` cannot run: {e}"));
    assert!(
        out.status.success(),
        "{test}: the glTF validator rejects {}:\n{}{}",
        path.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
