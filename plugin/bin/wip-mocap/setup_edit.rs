//! What `survey` and `assign` share: capture setup files edited in place (they write what they found into
//! them), keeping the user's comments, order and layout; and reading a source for some seconds.

use glam::DVec3;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use wip_mocap::device::setup::CaptureSetup;
use wip_mocap::device::{DeviceSample, SourceHandle, SourceMessage, SourceStatus};
use wip_mocap::skeleton::{Anchors, LayoutRegistry};

/// A capture setup file being edited.
pub(crate) struct SetupDoc {
    /// Where it is.
    pub(crate) path: PathBuf,
    /// Its TOML, editable.
    pub(crate) doc: toml_edit::DocumentMut,
}

impl SetupDoc {
    /// Reads and parses the file as TOML (not yet as a setup: what the command fills in may be missing).
    pub(crate) fn read(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let doc = text
            .parse()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            doc,
        })
    }

    /// Checks the edited file, then replaces the file with it: the whole capture setup with `Check::Setup`,
    /// only its anchors with `Check::Anchors` (a setup being surveyed may not name its tags yet). `what`
    /// names the edit in the error.
    pub(crate) fn save(&self, what: &str, check: Check) -> Result<(), String> {
        let text = self.doc.to_string();
        let invalid = |e: String| {
            format!(
                "the {what} setup is not valid, so {} was left as it was: {e}",
                self.path.display()
            )
        };
        match check {
            Check::Setup => {
                CaptureSetup::parse(
                    &text,
                    &self.path.display().to_string(),
                    &LayoutRegistry::default(),
                )
                .map_err(|e| invalid(e.to_string()))?;
            }
            Check::Anchors => {
                anchors_with_ids(self).map_err(invalid)?;
            }
        }
        write_replacing(&self.path, &text)
    }
}

/// What [`SetupDoc::save`] checks before it writes.
pub(crate) enum Check {
    /// The whole capture setup.
    Setup,
    /// The anchors alone.
    Anchors,
}

/// The setup's anchors with their positions and device ids, in the setup's order.
pub(crate) fn anchors_with_ids(setup: &SetupDoc) -> Result<(Anchors, Vec<String>), String> {
    let named = anchor_ids(setup)?;
    let path = setup.path.display();
    let mut positions = Vec::new();
    for (name, _) in &named {
        let p = setup.doc["anchors"][name.as_str()]
            .get("position")
            .and_then(|p| p.as_array())
            .and_then(|a| {
                a.iter()
                    .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                    .collect::<Option<Vec<f64>>>()
            })
            .filter(|v| v.len() == 3)
            .ok_or_else(|| format!("{path}: anchor `{name}` needs `position = [x, y, z]` (metres; `wip-mocap survey` measures them)"))?;
        positions.push(DVec3::new(p[0], p[1], p[2]));
    }
    let anchors = Anchors {
        names: named.iter().map(|(n, _)| n.clone()).collect(),
        positions,
    };
    anchors.validate().map_err(|e| format!("{path}: {e}"))?;
    Ok((anchors, named.into_iter().map(|(_, id)| id).collect()))
}

/// The setup's anchors as (name, device id), in the setup's order: `anchor_o`, `anchor_x`, `anchor_z`, then
/// the others by name.
pub(crate) fn anchor_ids(setup: &SetupDoc) -> Result<Vec<(String, String)>, String> {
    let path = &setup.path;
    let table = setup
        .doc
        .get("anchors")
        .and_then(|t| t.as_table_like())
        .ok_or_else(|| format!("{}: no [anchors] table", path.display()))?;
    let mut names: Vec<String> = ["anchor_o", "anchor_x", "anchor_z"]
        .map(String::from)
        .to_vec();
    for n in &names {
        if table.get(n).is_none() {
            return Err(format!(
                "{}: [anchors] has no `{n}` (the reference anchors are anchor_o, anchor_x and anchor_z)",
                path.display()
            ));
        }
    }
    let mut others: Vec<String> = table
        .iter()
        .map(|(k, _)| k.to_string())
        .filter(|k| !names.contains(k))
        .collect();
    others.sort();
    names.extend(others);
    names
        .into_iter()
        .map(|n| {
            let id = table
                .get(&n)
                .and_then(|e| e.get("id"))
                .and_then(|id| id.as_str())
                .ok_or_else(|| format!("{}: anchor `{n}` has no `id` string", path.display()))?
                .to_string();
            Ok((n, id))
        })
        .collect()
}

/// Writes `text` to a sibling file, then renames it over `path`, so a crash leaves the old file whole.
fn write_replacing(path: &Path, text: &str) -> Result<(), String> {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".part");
    let part = path.with_file_name(name);
    std::fs::write(&part, text).map_err(|e| format!("{}: {e}", part.display()))?;
    std::fs::rename(&part, path).map_err(|e| {
        format!(
            "the edited setup is in {}, but it could not replace {}: {e}",
            part.display(),
            path.display()
        )
    })
}

/// How long a silent source may keep [`read_for`] waiting beyond its seconds.
const GRACE: Duration = Duration::from_secs(10);

/// Hands `seconds` of the source's samples (by their time stamps) to `on_sample`, or fewer when the source
/// ends or falls silent; returns how many it read. Status changes are printed.
pub(crate) fn read_for(
    source: &SourceHandle,
    seconds: f64,
    mut on_sample: impl FnMut(&DeviceSample),
) -> u64 {
    let started = Instant::now();
    let limit = Duration::from_secs_f64(seconds) + GRACE;
    let mut first_t = None;
    let mut samples = 0;
    loop {
        if started.elapsed() > limit {
            eprintln!("stopped: no more ranges within {} s", limit.as_secs());
            return samples;
        }
        match source.rx.recv_timeout(Duration::from_millis(100)) {
            Ok(SourceMessage::Sample(s)) => {
                let t0 = *first_t.get_or_insert(s.t);
                if s.t - t0 > seconds {
                    return samples;
                }
                samples += 1;
                on_sample(&s);
            }
            Ok(SourceMessage::Status(SourceStatus::Finished)) => return samples,
            Ok(SourceMessage::Status(status)) => eprintln!("event: {status:?}"),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return samples,
        }
    }
}
