//! The Bevy layer's error type: what can go wrong while an app opens sources, records takes and binds rigs.

use super::devices::SourceId;
use std::path::PathBuf;

/// An error of the plugin's public API. Each says what was wrong and where (the URI, the file and line, the
/// source, the subject); the variants let an app react to the kind without reading the text.
#[derive(Debug, thiserror::Error)]
pub enum MocapError {
    /// A source URI that does not parse or cannot be opened (an unknown scheme, a port in use, an
    /// unreadable file, a feature not built in).
    #[error("{0}")]
    Source(String),
    /// A source that implies no capture setup of its own (hardware, a raw recording): which device sits
    /// where must be given.
    #[error(
        "{uri}: this source needs a capture setup (which device sits where): use add_with_setup or a setup file"
    )]
    NeedsSetup {
        /// The source.
        uri: String,
    },
    /// A capture setup file that cannot be read or says something wrong (file and line).
    #[error(transparent)]
    Setup(#[from] crate::device::setup::SetupError),
    /// A capture setup file with no `sources = [...]` to open at start-up.
    #[error("{path}: the setup lists no `sources = [...]` to open")]
    NoSources {
        /// The file.
        path: PathBuf,
    },
    /// No source has this id (never added, or removed).
    #[error("no source {0:?}")]
    UnknownSource(SourceId),
    /// A subject name the source's capture setup does not have.
    #[error("subject `{subject}` is not in the capture setup of {uri}")]
    UnknownSubject {
        /// The name asked for.
        subject: String,
        /// The source.
        uri: String,
    },
    /// A second recording of a source that is already recording.
    #[error("{uri} is already recording to {path}")]
    AlreadyRecording {
        /// The source.
        uri: String,
        /// Where it records to.
        path: PathBuf,
    },
    /// A take's file that cannot be created or written (an existing file is never replaced).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A glTF rig that cannot be read, or is not a rig of the kind asked for (no humanoid bones, no legs).
    #[error("{0}")]
    Rig(crate::rig::RigMapError),
    /// A bone map that does not fit the rig (a bone it names is not there).
    #[error("{0}")]
    Map(crate::rig::RigMapError),
    /// A recorded take that could not be exported (unreadable, no anchors in its header, a rig that cannot
    /// be driven, an output that cannot be written); the text names the file.
    #[error("{0}")]
    Export(String),
    /// A calibration's result asked for before it finished, or after it failed.
    #[error("{uri} has no finished {what}: run it first, and wait for its result")]
    NoResult {
        /// Which calibration (`tag assignment`, `anchor survey`).
        what: &'static str,
        /// The source.
        uri: String,
    },
    /// A calibration to save with no file given and none the source was opened from.
    #[error("{uri} was not opened from a capture setup file: name the file to save into")]
    NoSetupFile {
        /// The source.
        uri: String,
    },
    /// A capture setup file that cannot be read, edited or written.
    #[error(transparent)]
    SetupFile(#[from] crate::device::setup_file::SetupFileError),
    /// A placement check that cannot be made (a layout it does not know, a tag count that does not fit).
    #[error(transparent)]
    Placement(#[from] crate::calibrate::placement::PlacementError),
}
