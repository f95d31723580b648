//! Capture setup files edited in place: the anchor survey and the tag assignment write what they found into
//! the setup (`wip-mocap survey`, `wip-mocap assign`, and the Bevy layer's
//! `UwbDevices::save_anchor_survey` / `save_tag_assignment`), keeping the user's comments, order and layout,
//! which parsing and writing the setup anew would lose. A file is checked before it is replaced, and
//! replaced whole (written beside it, then renamed), so a failed edit leaves the old file as it was.

use super::setup::CaptureSetup;
use crate::calibrate::assign::Assignment;
use crate::calibrate::survey::SurveyResult;
use crate::skeleton::{Anchors, LayoutRegistry};
use glam::DVec3;
use std::path::{Path, PathBuf};

/// A setup file that cannot be read, edited or written: the text names the file and what was wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct SetupFileError {
    /// The file.
    pub path: PathBuf,
    /// What was wrong, the file named.
    pub message: String,
}

/// What [`SetupFile::save`] checks before it writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SetupCheck {
    /// The whole capture setup.
    Setup,
    /// The anchors alone (a setup being surveyed may not name its tags yet).
    Anchors,
}

/// A capture setup file being edited.
#[derive(Clone, Debug)]
pub struct SetupFile {
    path: PathBuf,
    doc: toml_edit::DocumentMut,
}

impl SetupFile {
    /// Reads and parses the file as TOML (not yet as a setup: what the edit fills in may be missing).
    pub fn read(path: &Path) -> Result<Self, SetupFileError> {
        let fail = |e: String| SetupFileError {
            path: path.to_path_buf(),
            message: format!("{}: {e}", path.display()),
        };
        let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
        let doc = text
            .parse()
            .map_err(|e: toml_edit::TomlError| fail(e.to_string()))?;
        Ok(Self {
            path: path.to_path_buf(),
            doc,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn error(&self, message: String) -> SetupFileError {
        SetupFileError {
            path: self.path.clone(),
            message,
        }
    }

    /// The setup's anchors as (name, device id), in the setup's order: `anchor_o`, `anchor_x`,
    /// `anchor_z`, then the others by name.
    pub fn anchor_ids(&self) -> Result<Vec<(String, String)>, SetupFileError> {
        let path = self.path.display();
        let table = self
            .doc
            .get("anchors")
            .and_then(|t| t.as_table_like())
            .ok_or_else(|| self.error(format!("{path}: no [anchors] table")))?;
        let mut names: Vec<String> = ["anchor_o", "anchor_x", "anchor_z"]
            .map(String::from)
            .to_vec();
        for n in &names {
            if table.get(n).is_none() {
                return Err(self.error(format!(
                    "{path}: [anchors] has no `{n}` (the reference anchors are anchor_o, anchor_x and anchor_z)"
                )));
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
                    .ok_or_else(|| self.error(format!("{path}: anchor `{n}` has no `id` string")))?
                    .to_string();
                Ok((n, id))
            })
            .collect()
    }

    /// The setup's anchors with their positions, and their device ids, in the setup's order.
    pub fn anchors(&self) -> Result<(Anchors, Vec<String>), SetupFileError> {
        let named = self.anchor_ids()?;
        let path = self.path.display();
        let mut positions = Vec::new();
        for (name, _) in &named {
            let p = self.doc["anchors"][name.as_str()]
                .get("position")
                .and_then(|p| p.as_array())
                .and_then(|a| {
                    a.iter()
                        .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                        .collect::<Option<Vec<f64>>>()
                })
                .filter(|v| v.len() == 3)
                .ok_or_else(|| self.error(format!("{path}: anchor `{name}` needs `position = [x, y, z]` (metres; `wip-mocap survey` measures them)")))?;
            positions.push(DVec3::new(p[0], p[1], p[2]));
        }
        let anchors = Anchors {
            names: named.iter().map(|(n, _)| n.clone()).collect(),
            positions,
        };
        anchors
            .validate()
            .map_err(|e| self.error(format!("{path}: {e}")))?;
        Ok((anchors, named.into_iter().map(|(_, id)| id).collect()))
    }

    /// The index and layout name (`feet` when not given) of the `[[subject]]` named `subject`, or of the
    /// first one.
    pub fn subject(&self, subject: Option<&str>) -> Result<(usize, String), SetupFileError> {
        let path = self.path.display();
        let subjects = self
            .doc
            .get("subject")
            .and_then(|s| s.as_array_of_tables())
            .filter(|s| !s.is_empty())
            .ok_or_else(|| {
                self.error(format!(
                    "{path}: no [[subject]]; add one with its name and layout, and run assign again"
                ))
            })?;
        let index = match subject {
            None => 0,
            Some(name) => subjects
                .iter()
                .position(|s| s.get("name").and_then(|n| n.as_str()) == Some(name))
                .ok_or_else(|| self.error(format!("{path}: no [[subject]] named `{name}`")))?,
        };
        let layout = subjects
            .get(index)
            .and_then(|s| s.get("layout"))
            .and_then(|l| l.as_str())
            .unwrap_or("feet")
            .to_string();
        Ok((index, layout))
    }

    /// Writes the assignment's tags as the `sites` of the `[[subject]]` named `subject` (the first when
    /// `None`).
    pub fn set_subject_sites(
        &mut self,
        subject: Option<&str>,
        assignment: &Assignment,
    ) -> Result<(), SetupFileError> {
        let (index, _) = self.subject(subject)?;
        let mut sites = toml_edit::InlineTable::new();
        for s in &assignment.sites {
            sites.insert(&s.site, s.tag.as_str().into());
        }
        let table = self
            .doc
            .get_mut("subject")
            .and_then(|s| s.as_array_of_tables_mut())
            .and_then(|s| s.get_mut(index))
            .expect("found by subject()");
        table["sites"] = toml_edit::value(sites);
        Ok(())
    }

    /// Writes the surveyed anchors' positions, each to the setup's anchor of the same device id (the
    /// survey names its anchors by their ids), to the millimetre. An anchor the survey did not place is an
    /// error, and nothing is written.
    pub fn set_anchor_positions(&mut self, survey: &SurveyResult) -> Result<(), SetupFileError> {
        let named = self.anchor_ids()?;
        let mut placed = Vec::with_capacity(named.len());
        for (name, id) in &named {
            let surveyed = survey
                .anchors
                .iter()
                .find(|a| a.name == *id)
                .ok_or_else(|| {
                    self.error(format!(
                        "{}: the survey did not place anchor `{name}` (device `{id}`)",
                        self.path.display()
                    ))
                })?;
            placed.push((name, surveyed.position));
        }
        for (name, p) in placed {
            let mut position = toml_edit::Array::new();
            for v in [p.x, p.y, p.z] {
                // Millimetres: what a survey by ranges can resolve, and a file a person can read.
                position.push((v * 1000.0).round() / 1000.0 + 0.0);
            }
            self.doc["anchors"][name.as_str()]["position"] = toml_edit::value(position);
        }
        Ok(())
    }

    /// Checks the edited file, then replaces the file with it. `what` names the edit in the error.
    pub fn save(&self, what: &str, check: SetupCheck) -> Result<(), SetupFileError> {
        let text = self.doc.to_string();
        let invalid = |e: String| {
            self.error(format!(
                "the {what} setup is not valid, so {} was left as it was: {e}",
                self.path.display()
            ))
        };
        match check {
            SetupCheck::Setup => {
                CaptureSetup::parse(
                    &text,
                    &self.path.display().to_string(),
                    &LayoutRegistry::default(),
                )
                .map_err(|e| invalid(e.to_string()))?;
            }
            SetupCheck::Anchors => {
                let edited = Self {
                    path: self.path.clone(),
                    doc: self.doc.clone(),
                };
                edited.anchors().map_err(|e| invalid(e.message))?;
            }
        }
        self.write_replacing(&text)
    }

    /// Writes `text` to a sibling file, then renames it over the file, so a crash leaves the old file
    /// whole.
    fn write_replacing(&self, text: &str) -> Result<(), SetupFileError> {
        let path = &self.path;
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".part");
        let part = path.with_file_name(name);
        std::fs::write(&part, text).map_err(|e| self.error(format!("{}: {e}", part.display())))?;
        std::fs::rename(&part, path).map_err(|e| {
            self.error(format!(
                "the edited setup is in {}, but it could not replace {}: {e}",
                part.display(),
                path.display()
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::assign::{Decision, DecisionKind, SiteTag};
    use crate::calibrate::survey::SurveyedAnchor;

    const SETUP: &str = "# my studio\n[anchors]\nanchor_o = { id = \"A0\", position = [0, 0, 0] }\nanchor_x = { id = \"A1\", position = [3, 0, 0] }  # by the door\nanchor_z = { id = \"A2\", position = [0, 0, 3] }\n\n[[subject]]\nname = \"performer\"\nlayout = \"feet\"\n";

    fn assignment() -> Assignment {
        let sites = ["pelvis", "l_foot", "r_foot", "head", "l_wrist", "r_wrist"]
            .iter()
            .enumerate()
            .map(|(k, s)| SiteTag {
                site: s.to_string(),
                tag: format!("T{k}"),
            })
            .collect();
        Assignment {
            sites,
            decisions: vec![Decision {
                kind: DecisionKind::Head,
                what: "head".into(),
                confidence: 1.0,
            }],
            confidence: 1.0,
            bins: 100,
            walking_bins: 50,
        }
    }

    #[test]
    fn sites_and_surveyed_anchors_are_written_keeping_the_comments() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("setup.toml");
        std::fs::write(&path, SETUP).unwrap();
        let mut file = SetupFile::read(&path).unwrap();
        // The tags are not named yet: not a whole setup, so only the anchors may be checked.
        assert!(file.save("as read", SetupCheck::Setup).is_err());
        assert_eq!(file.subject(Some("performer")).unwrap(), (0, "feet".into()));
        assert!(
            file.subject(Some("nobody"))
                .unwrap_err()
                .message
                .contains("`nobody`")
        );
        file.set_subject_sites(None, &assignment()).unwrap();
        let surveyed = |name: &str, position: DVec3| SurveyedAnchor {
            name: name.into(),
            position,
            residual_m: 0.0,
            pairs: 2,
        };
        let survey = SurveyResult {
            anchors: vec![
                surveyed("A0", DVec3::ZERO),
                surveyed("A1", DVec3::new(3.1234, 0.0, 0.0)),
                surveyed("A2", DVec3::new(0.0, 0.0, 2.9)),
            ],
            outliers: vec![],
            pairs_used: 3,
            samples_used: 30,
            redundancy: 0,
            walk: crate::calibrate::WalkOutcome::NoTags,
        };
        file.set_anchor_positions(&survey).unwrap();
        file.save("assigned", SetupCheck::Setup).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("# my studio") && text.contains("# by the door"),
            "{text}"
        );
        let setup = CaptureSetup::parse(&text, "setup.toml", &LayoutRegistry::default()).unwrap();
        let subject = &setup.subjects[0];
        let r_wrist = subject
            .layout
            .site_names()
            .iter()
            .position(|n| n == "r_wrist")
            .unwrap();
        assert_eq!(subject.site_ids[r_wrist], "T5");
        assert!((setup.anchors.positions[1].x - 3.123).abs() < 1e-9);
        assert!(!dir.path().join("setup.toml.part").exists());
        // A survey that did not place one of the setup's anchors is refused, and the file stays.
        let short = SurveyResult {
            anchors: survey.anchors[..2].to_vec(),
            ..survey
        };
        assert!(file.set_anchor_positions(&short).is_err());
        assert!(SetupFile::read(&dir.path().join("missing.toml")).is_err());
    }
}
