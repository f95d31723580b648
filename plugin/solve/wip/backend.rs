//! Inference backends behind one API: ONNX Runtime loaded at run time, or tract (pure Rust).
//!
//! `ort` calls its C API through one process-global function table (`ort::set_api`), so a process runs
//! one backend: the first model loaded picks it ([`Backend::Auto`]: ONNX Runtime when its library is
//! found, else tract), later loads share it, and asking for the other one afterwards is a clear
//! [`BackendError::Conflict`]. To compare backends, run two processes (the CLI's `bench` does).
//!
//! ONNX Runtime is found, in order, at `ORT_DYLIB_PATH`, inside an installed Python `onnxruntime` package
//! (`onnxruntime/capi/libonnxruntime.so.*` under the active virtual environment, the user's and the
//! system's site-packages), then by the system loader's own search (`libonnxruntime.so`). It is never
//! downloaded and never linked at build time.

use std::path::{Path, PathBuf};
#[cfg(feature = "wip-runtime")]
use std::sync::{Mutex, OnceLock};

/// Which inference engine runs the model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Backend {
    /// ONNX Runtime when its library can be found, else tract.
    #[default]
    Auto,
    /// ONNX Runtime (fast; needs its shared library).
    OnnxRuntime,
    /// tract (pure Rust, always available).
    Tract,
}

impl Backend {
    /// Parses `auto`, `onnxruntime` (or `ort`), `tract`.
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        match s {
            "auto" => Ok(Self::Auto),
            "onnxruntime" | "ort" => Ok(Self::OnnxRuntime),
            "tract" => Ok(Self::Tract),
            other => Err(
                format!("unknown backend `{other}`: expected auto, onnxruntime or tract").into(),
            ),
        }
    }
}

/// The backend a process actually runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ActiveBackend {
    /// ONNX Runtime from this library file, with its version string.
    OnnxRuntime {
        /// The shared library that was loaded.
        library: PathBuf,
        /// ONNX Runtime's version.
        version: String,
    },
    /// tract through `ort-tract`.
    Tract,
}

impl ActiveBackend {
    /// `onnxruntime` or `tract`, for reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::OnnxRuntime { .. } => "onnxruntime",
            Self::Tract => "tract",
        }
    }

    /// A one-line description (which library, which version).
    pub fn describe(&self) -> String {
        match self {
            Self::OnnxRuntime { library, version } => {
                format!("ONNX Runtime {version} ({})", library.display())
            }
            Self::Tract => "tract (pure Rust, ort-tract 0.5)".into(),
        }
    }

    #[cfg_attr(not(feature = "wip-runtime"), allow(dead_code))]
    fn satisfies(&self, requested: Backend) -> bool {
        matches!(
            (requested, self),
            (Backend::Auto, _)
                | (Backend::OnnxRuntime, Self::OnnxRuntime { .. })
                | (Backend::Tract, Self::Tract)
        )
    }
}

/// Why no backend could be started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// ONNX Runtime's library was not found or would not load.
    #[error("ONNX Runtime is not available: {0}")]
    OnnxRuntimeUnavailable(String),
    /// This process already runs the other backend.
    #[error(
        "this process already runs {active}; ort's backend is process-global, so {requested:?} cannot be started as well (use one backend per process)"
    )]
    Conflict {
        /// What was asked for.
        requested: Backend,
        /// What runs.
        active: String,
    },
    /// The backend loaded but its environment could not be created.
    #[error("{backend}: {message}")]
    Environment {
        /// The backend.
        backend: String,
        /// Its message.
        message: String,
    },
}

#[cfg(feature = "wip-runtime")]
/// The process's backend and its `ort` environment.
pub(crate) struct Runtime {
    pub(crate) backend: ActiveBackend,
    pub(crate) env: ort::environment::Environment,
}

#[cfg(feature = "wip-runtime")]
static RUNTIME: OnceLock<Runtime> = OnceLock::new();
#[cfg(feature = "wip-runtime")]
static STARTING: Mutex<()> = Mutex::new(());

#[cfg(feature = "wip-runtime")]
/// The process's runtime, starting it on first use with the requested backend.
pub(crate) fn runtime(requested: Backend) -> Result<&'static Runtime, BackendError> {
    let _one_at_a_time = STARTING.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(rt) = RUNTIME.get() {
        return if rt.backend.satisfies(requested) {
            Ok(rt)
        } else {
            Err(BackendError::Conflict {
                requested,
                active: rt.backend.describe(),
            })
        };
    }
    let backend = match requested {
        Backend::Tract => install_tract()?,
        Backend::OnnxRuntime => install_onnxruntime()?,
        Backend::Auto => match install_onnxruntime() {
            Ok(b) => b,
            Err(BackendError::OnnxRuntimeUnavailable(why)) => {
                log::info!("ONNX Runtime is not available ({why}); using tract");
                install_tract()?
            }
            Err(e) => return Err(e),
        },
    };
    log::info!("WiP inference backend: {}", backend.describe());
    let env = ort::init()
        .with_name("wip_mocap")
        .with_telemetry(false)
        .build()
        .map_err(|e| BackendError::Environment {
            backend: backend.describe(),
            message: e.to_string(),
        })?;
    Ok(RUNTIME.get_or_init(|| Runtime { backend, env }))
}

/// The backend this process runs, if one was started.
pub fn active_backend() -> Option<ActiveBackend> {
    #[cfg(feature = "wip-runtime")]
    return RUNTIME.get().map(|r| r.backend.clone());
    #[cfg(not(feature = "wip-runtime"))]
    None
}

#[cfg(feature = "wip-runtime")]
fn install_tract() -> Result<ActiveBackend, BackendError> {
    if !ort::set_api(ort_tract::api()) {
        return Err(already_set());
    }
    Ok(ActiveBackend::Tract)
}

/// Other code in this process installed an `ort` API before us: we cannot know which backend it is.
#[cfg(feature = "wip-runtime")]
fn already_set() -> BackendError {
    BackendError::Environment {
        backend: "ort".into(),
        message: "another part of this process already installed an ort backend (ort::set_api); \
                  wip_mocap must start the backend itself"
            .into(),
    }
}

#[cfg(feature = "wip-runtime")]
fn install_onnxruntime() -> Result<ActiveBackend, BackendError> {
    let candidates = onnxruntime_candidates();
    let mut tried = Vec::new();
    for path in &candidates {
        match load_onnxruntime(path) {
            Ok(b) => return Ok(b),
            Err(LoadFailure::AlreadySet) => return Err(already_set()),
            Err(LoadFailure::Unusable(e)) => tried.push(format!("{}: {e}", path.display())),
        }
    }
    Err(BackendError::OnnxRuntimeUnavailable(if tried.is_empty() {
        "no library found (set ORT_DYLIB_PATH, or `pip install onnxruntime`)".into()
    } else {
        format!(
            "tried {} (set ORT_DYLIB_PATH to a libonnxruntime ≥ 1.24)",
            tried.join("; ")
        )
    }))
}

/// Where ONNX Runtime's library may be, in search order.
pub fn onnxruntime_candidates() -> Vec<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        // An explicit path is the only candidate: silently using another library would hide a mistake.
        return vec![PathBuf::from(p)];
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Some(venv) = std::env::var_os("VIRTUAL_ENV") {
        roots.push(PathBuf::from(venv).join("lib"));
    }
    if let Some(home) = std::env::var_os("HOME") {
        roots.push(PathBuf::from(home).join(".local/lib"));
    }
    roots.extend(["/usr/local/lib", "/usr/lib"].iter().map(PathBuf::from));
    let mut found = Vec::new();
    for root in roots {
        for python in read_dir_sorted(&root)
            .into_iter()
            .filter(|p| file_name_starts(p, "python3"))
        {
            for packages in ["site-packages", "dist-packages"] {
                let capi = python.join(packages).join("onnxruntime/capi");
                found.extend(
                    read_dir_sorted(&capi)
                        .into_iter()
                        .filter(|p| file_name_starts(p, "libonnxruntime.so")),
                );
            }
        }
    }
    found.push(PathBuf::from(format!(
        "{}onnxruntime{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    )));
    found
}

fn read_dir_sorted(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn file_name_starts(p: &Path, prefix: &str) -> bool {
    p.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with(prefix) && !n.contains("providers"))
}

/// Why one candidate library was not taken.
#[cfg(feature = "wip-runtime")]
enum LoadFailure {
    /// Not loadable, not ONNX Runtime, or too old.
    Unusable(String),
    /// It loaded, but an `ort` API was installed already.
    AlreadySet,
}

#[cfg(feature = "wip-runtime")]
impl From<String> for LoadFailure {
    fn from(s: String) -> Self {
        Self::Unusable(s)
    }
}

#[cfg(feature = "wip-runtime")]
fn load_onnxruntime(path: &Path) -> Result<ActiveBackend, LoadFailure> {
    // SAFETY: loading a shared library runs its initialisers; ONNX Runtime's are sound, and a path that is
    // not ONNX Runtime fails the symbol lookup below before anything from it is called.
    let lib = unsafe { libloading::Library::new(path) }.map_err(|e| e.to_string())?;
    // SAFETY: `OrtGetApiBase` has this signature in every ONNX Runtime release (onnxruntime_c_api.h).
    let get_base = unsafe {
        lib.get::<unsafe extern "C" fn() -> *const ort::sys::OrtApiBase>(b"OrtGetApiBase")
    }
    .map_err(|_| "not ONNX Runtime (no `OrtGetApiBase`)".to_string())?;
    // SAFETY: the function takes no arguments and returns a static table or null.
    let base = unsafe { get_base() };
    if base.is_null() {
        return Err(LoadFailure::Unusable(
            "`OrtGetApiBase` returned null".into(),
        ));
    }
    // SAFETY: `base` points at ONNX Runtime's static `OrtApiBase`.
    let (version, api) = unsafe {
        let version_ptr = ((*base).GetVersionString)();
        let version = if version_ptr.is_null() {
            "unknown".to_string()
        } else {
            std::ffi::CStr::from_ptr(version_ptr)
                .to_string_lossy()
                .into_owned()
        };
        (version, ((*base).GetApi)(ort::sys::ORT_API_VERSION))
    };
    if api.is_null() {
        return Err(LoadFailure::Unusable(format!(
            "ONNX Runtime {version} does not offer C API version {} (too old)",
            ort::sys::ORT_API_VERSION
        )));
    }
    // SAFETY: `api` points at ONNX Runtime's static function table, at least as long as the struct of this
    // API version; copying it is what `ort` itself does with its own loader.
    let installed = ort::set_api(unsafe { std::ptr::read(api) });
    // The table's function pointers live in the library: it must never be unloaded.
    std::mem::forget(lib);
    if !installed {
        return Err(LoadFailure::AlreadySet);
    }
    Ok(ActiveBackend::OnnxRuntime {
        library: path.to_path_buf(),
        version,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backend_names_parse() {
        assert_eq!(Backend::parse("auto"), Ok(Backend::Auto));
        assert_eq!(Backend::parse("ort"), Ok(Backend::OnnxRuntime));
        assert_eq!(Backend::parse("tract"), Ok(Backend::Tract));
        assert!(
            Backend::parse("cuda")
                .unwrap_err()
                .to_string()
                .contains("cuda")
        );
    }

    #[test]
    #[cfg(feature = "wip-runtime")]
    fn a_file_that_is_not_onnxruntime_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("libonnxruntime.so");
        std::fs::write(&p, b"garbage").unwrap();
        match load_onnxruntime(&p) {
            Err(LoadFailure::Unusable(e)) => assert!(!e.is_empty()),
            _ => panic!("garbage was accepted as ONNX Runtime"),
        }
    }
}
