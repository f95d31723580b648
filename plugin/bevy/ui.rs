//! egui panels (feature `egui`): the devices (URI, status, per-link rate, age and quality, and a button
//! that records a take of the source's first subject into the working directory, then one that exports the
//! take to an animated glTF and BVH) and the subjects (solver, latency, confidence, dropped frames, lost or
//! not).

use super::devices::{
    AssignStatus, DeviceSource, DeviceStatus, PlacementStatus, SourceId, SurveyStatus, UwbDevices,
};
use super::reconstruction::{MocapPose, MocapSubject, MocapSubjectStatus};
use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};

/// Adds the panels (and `EguiPlugin` if the app has none yet). In an app without Bevy's `RenderPlugin`
/// (headless: `MinimalPlugins`) it adds nothing and says so, so the same plugin group runs in tests and CI
/// without a GPU. Add it after `DefaultPlugins`.
pub struct MocapUiPlugin;

impl Plugin for MocapUiPlugin {
    fn build(&self, app: &mut App) {
        if !app.is_plugin_added::<bevy::render::RenderPlugin>() {
            info!("MocapUiPlugin: no RenderPlugin in this app (headless); the egui panels are off");
            return;
        }
        if !app.is_plugin_added::<EguiPlugin>() {
            app.add_plugins(EguiPlugin::default());
        }
        app.add_systems(EguiPrimaryContextPass, mocap_panels);
    }
}

fn status_text(s: &DeviceStatus) -> String {
    match s {
        DeviceStatus::Starting => "starting".into(),
        DeviceStatus::Connected => "connected".into(),
        DeviceStatus::Disconnected(why) => format!("disconnected: {why}"),
        DeviceStatus::Error(e) => format!("error: {e}"),
        DeviceStatus::Finished => "finished".into(),
    }
}

fn mocap_panels(
    mut contexts: EguiContexts,
    mut devices: Option<ResMut<UwbDevices>>,
    mut last_note: Local<Option<String>>,
    mut exports: Local<TakeExports>,
    subjects: Query<(
        Option<&Name>,
        &MocapSubject,
        &MocapPose,
        &MocapSubjectStatus,
    )>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    // Presses, applied once the panel is drawn.
    let mut actions: Vec<Action> = Vec::new();
    egui::Window::new("wip_mocap")
        .default_pos([8.0, 8.0])
        .show(ctx, |ui| {
            ui.heading("Devices");
            match devices.as_ref() {
                None => {
                    ui.label("(no device plugin)");
                }
                Some(d) if d.is_empty() => {
                    ui.label("no sources");
                }
                Some(d) => {
                    for (id, src) in d.iter() {
                        ui.collapsing(format!("#{} {}", id.0, src.uri), |ui| {
                            ui.label(status_text(&src.status));
                            match d.recording(id) {
                                Some((path, samples)) => {
                                    ui.horizontal(|ui| {
                                        ui.label(format!(
                                            "recording {} ({samples} samples)",
                                            path.display()
                                        ));
                                        if ui.button("Stop").clicked() {
                                            actions.push(Action::StopRecording(id));
                                        }
                                    });
                                }
                                None => {
                                    if let Some(first) = src.setup.subjects.first()
                                        && ui.button("Record take").clicked()
                                    {
                                        actions.push(Action::Record(id, first.name.clone()));
                                    }
                                }
                            }
                            placement_row(ui, d, id, src, &mut actions);
                            survey_row(ui, d, id, src, &mut actions);
                            assign_row(ui, d, id, src, &mut actions);
                            ui.label(format!(
                                "samples {}  malformed {}  dropped {}  reconnects {}  lost {}  foreign {}",
                                src.counters.samples,
                                src.counters.malformed,
                                src.counters.dropped_overflow,
                                src.counters.reconnects,
                                src.counters.lost_packets,
                                src.counters.foreign_packets
                            ));
                            let unknown: u64 =
                                src.unknown_ids().values().sum::<u64>() + src.unknown_other();
                            if unknown > 0 {
                                ui.label(format!(
                                    "samples from devices the setup does not name: {unknown} ({} ids{})",
                                    src.unknown_ids().len(),
                                    if src.unknown_other() > 0 { ", and more" } else { "" }
                                ));
                            }
                            egui::Grid::new(("links", id.0))
                                .striped(true)
                                .show(ui, |ui| {
                                    ui.label("link");
                                    ui.label("Hz");
                                    ui.label("age ms");
                                    ui.label("quality");
                                    ui.end_row();
                                    for ((a, b), link) in &src.links {
                                        ui.label(format!("{a}–{b}"));
                                        ui.label(format!("{:.0}", link.rate_hz));
                                        ui.label(format!("{:.0}", src.link_age_s(link) * 1e3));
                                        ui.label(format!("{:.2}", link.quality));
                                        ui.end_row();
                                    }
                                });
                        });
                    }
                }
            }
            if let Some(note) = last_note.as_ref() {
                ui.label(note);
            }
            exports.row(ui);
            ui.separator();
            ui.heading("Subjects");
            for (name, subject, pose, status) in &subjects {
                let title = name.map_or(subject.setup_subject.clone(), |n| n.as_str().to_string());
                ui.collapsing(title, |ui| {
                    ui.label(format!("solver {}", status.solver));
                    ui.label(format!(
                        "latency {:.1} ms   confidence {:.2}   poses {}",
                        pose.latency_s * 1e3,
                        pose.confidence,
                        pose.updates
                    ));
                    ui.label(format!(
                        "frames submitted {}   dropped {}   failed {}",
                        status.frames_submitted, status.frames_dropped, status.frames_failed
                    ));
                    if status.samples_rejected + status.samples_rate_limited > 0 {
                        ui.label(format!(
                            "samples rejected {}   rate-limited {}",
                            status.samples_rejected, status.samples_rate_limited
                        ));
                    }
                    if status.lost {
                        ui.colored_label(egui::Color32::RED, "lost");
                    }
                    if let Some(e) = &status.last_error {
                        ui.label(format!("last error: {e}"));
                    }
                });
            }
        });
    if let Some(d) = devices.as_mut() {
        for action in actions {
            if let Some(note) = apply(d, action, &mut exports) {
                *last_note = Some(note);
            }
        }
    }
    Ok(())
}

/// A press in the panel.
enum Action {
    /// Record a take of the subject.
    Record(SourceId, String),
    /// Stop the source's recording.
    StopRecording(SourceId),
    /// Check the subject's tags' placement.
    CheckPlacement(SourceId, String),
    /// Survey the anchors.
    Survey(SourceId),
    /// Use the finished survey's anchors.
    UseAnchors(SourceId),
    /// Save them into the setup file.
    SaveAnchors(SourceId),
    /// Assign the subject's tags.
    Assign(SourceId, String),
    /// Settle left and right from a raised right hand and a lifted right knee.
    RaiseHand(SourceId),
    /// Use the finished assignment's tags.
    UseTags(SourceId),
    /// Save them into the setup file.
    SaveTags(SourceId),
}

/// Carries out a press; returns what to tell the user, if anything.
fn apply(d: &mut UwbDevices, action: Action, exports: &mut TakeExports) -> Option<String> {
    let saved = |what: &str, r: Result<std::path::PathBuf, super::MocapError>| match r {
        Ok(path) => format!("wrote the {what} to {}", path.display()),
        Err(e) => format!("could not save the {what}: {e}"),
    };
    let failed = |what: &str, r: Result<(), super::MocapError>| {
        r.err().map(|e| format!("could not {what}: {e}"))
    };
    match action {
        Action::Record(id, subject) => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |t| t.as_secs());
            let path = std::path::PathBuf::from(format!("take-{}-{stamp}.csv", id.0));
            Some(match d.start_recording(id, &subject, &path) {
                Ok(()) => format!("recording `{subject}` to {}", path.display()),
                Err(e) => format!("could not record: {e}"),
            })
        }
        Action::StopRecording(id) => Some(match d.stop_recording(id) {
            Some(Ok((path, n))) => {
                let note = format!("wrote {n} samples to {}", path.display());
                exports.recorded(path);
                note
            }
            Some(Err(e)) => format!("the take stopped with an error: {e}"),
            None => "nothing was recording".into(),
        }),
        Action::CheckPlacement(id, subject) => failed(
            "check the placement",
            d.start_placement_check(id, &subject, PLACEMENT_CHECK_S),
        ),
        Action::Survey(id) => failed("survey the anchors", d.start_anchor_survey(id, SURVEY_S)),
        Action::UseAnchors(id) => failed("use the surveyed anchors", d.use_anchor_survey(id))
            .or_else(|| Some("using the surveyed anchors".into())),
        Action::SaveAnchors(id) => Some(saved("surveyed anchors", d.save_anchor_survey(id, None))),
        Action::Assign(id, subject) => failed(
            "assign the tags",
            d.start_tag_assignment(id, &subject, ASSIGN_S),
        ),
        Action::RaiseHand(id) => failed(
            "listen for the raised hand and knee",
            d.start_raised_hand(id, crate::calibrate::assign::RAISED_HAND_S),
        ),
        Action::UseTags(id) => failed("use the assigned tags", d.use_tag_assignment(id))
            .or_else(|| Some("using the assigned tags".into())),
        Action::SaveTags(id) => Some(saved("assigned tags", d.save_tag_assignment(id, None))),
    }
}

/// "Use" and "Save" buttons for a finished calibration; "Save" only where the source came from a setup
/// file.
fn use_and_save(
    ui: &mut egui::Ui,
    src: &DeviceSource,
    actions: &mut Vec<Action>,
    use_it: Action,
    save: Action,
) {
    ui.horizontal(|ui| {
        if ui
            .button("Use")
            .on_hover_text("from now on, in this app")
            .clicked()
        {
            actions.push(use_it);
        }
        if let Some(file) = &src.setup_file
            && ui
                .button("Save")
                .on_hover_text(format!("into {}", file.display()))
                .clicked()
        {
            actions.push(save);
        }
    });
}

/// The newest take recorded from the panel, and its export to an animation (feature `wip-runtime`: WiP-H
/// solves it; [`super::TakeExport`]).
#[derive(Default)]
struct TakeExports {
    take: Option<std::path::PathBuf>,
    #[cfg(feature = "wip-runtime")]
    running: Option<super::TakeExport>,
    note: Option<String>,
}

impl TakeExports {
    fn recorded(&mut self, take: std::path::PathBuf) {
        self.take = Some(take);
        self.note = None;
    }

    /// An "Export" button for the newest take, its progress and its outcome.
    fn row(&mut self, ui: &mut egui::Ui) {
        #[cfg(feature = "wip-runtime")]
        {
            if let Some(done) = self.running.as_mut().and_then(super::TakeExport::poll) {
                let (glb, bvh) = self.running.take().map_or_else(Default::default, |e| {
                    let (g, b) = e.outputs();
                    (g.display().to_string(), b.display().to_string())
                });
                self.note = Some(match done {
                    Ok(t) => format!("wrote {glb} and {bvh} ({} frames)", t.report.frames),
                    Err(e) => format!("could not export: {e}"),
                });
            }
            if let Some(running) = &self.running {
                ui.label(format!("exporting to {} …", running.outputs().0.display()));
            } else if let Some(take) = &self.take
                && ui
                    .button("Export take (glTF + BVH)")
                    .on_hover_text("WiP-H solves the take again onto the project's humanoid")
                    .clicked()
            {
                self.running = Some(super::TakeExport::start(take, None));
            }
        }
        #[cfg(not(feature = "wip-runtime"))]
        if self.take.is_some() {
            ui.label("(exporting a take needs the `wip-runtime` feature)");
        }
        if let Some(note) = &self.note {
            ui.label(note);
        }
    }
}

/// The source's first subject when it wears a human layout (`feet`, `knees`): what the placement check
/// knows.
fn first_human_subject(src: &DeviceSource) -> Option<&crate::device::setup::SetupSubject> {
    src.setup
        .subjects
        .first()
        .filter(|s| matches!(s.layout.name.as_str(), "feet" | "knees"))
}

/// Seconds of standing still a placement check listens to.
const PLACEMENT_CHECK_S: f64 = 5.0;
/// Seconds of ranges a survey listens to (the anchors' to each other, and the tags' of anyone walking
/// through the capture area meanwhile).
const SURVEY_S: f64 = 10.0;
/// Seconds of ordinary movement a tag assignment listens to.
const ASSIGN_S: f64 = 10.0;
/// Below this a decision of the tag assignment is in doubt (`wip-mocap assign`'s `--min-confidence`).
const MIN_CONFIDENCE: f64 = 0.9;

/// A source's tag assignment: its button, its progress, which tag it put where and how sure it is; then
/// "Use" and "Save", and the raised-hand prompt where left and right are in doubt.
fn assign_row(
    ui: &mut egui::Ui,
    devices: &UwbDevices,
    id: SourceId,
    src: &DeviceSource,
    actions: &mut Vec<Action>,
) {
    // The tags of a human layout, or of a quadruped's six.
    let Some(first) = src.setup.subjects.first().filter(|s| {
        matches!(s.layout.name.as_str(), "feet" | "knees")
            || (s.layout.name == "quadruped" && s.layout.sites.len() == 6)
    }) else {
        return;
    };
    match devices.raised_hand(id) {
        Some(AssignStatus::Running { progress, .. }) => {
            ui.add(egui::ProgressBar::new(progress as f32).text(format!(
                "{}; hold them there",
                crate::calibrate::assign::PROMPT
            )));
            return;
        }
        Some(AssignStatus::Done { result: Err(e), .. }) => {
            ui.label(e.to_string());
        }
        _ => {}
    }
    let again = match devices.tag_assignment(id) {
        Some(AssignStatus::Running { subject, progress }) => {
            ui.add(egui::ProgressBar::new(progress as f32).text(format!(
                "`{subject}`: move naturally, walk a few steps forwards"
            )));
            return;
        }
        Some(AssignStatus::Done { subject, result }) => {
            match result {
                Ok(a) => {
                    let sites: Vec<String> = a
                        .sites
                        .iter()
                        .map(|s| format!("{} {}", s.site, s.tag))
                        .collect();
                    ui.label(format!(
                        "`{subject}`: {} (confidence {:.2})",
                        sites.join(", "),
                        a.confidence
                    ));
                    if a.needs_prompt(MIN_CONFIDENCE) {
                        ui.label("the pelvis or the sides are in doubt");
                        if ui.button("Raise hands and right knee").clicked() {
                            actions.push(Action::RaiseHand(id));
                        }
                    } else {
                        use_and_save(ui, src, actions, Action::UseTags(id), Action::SaveTags(id));
                    }
                }
                Err(e) => {
                    ui.label(format!("could not assign `{subject}`'s tags: {e}"));
                }
            }
            true
        }
        None => false,
    };
    if ui
        .button(if again { "Assign again" } else { "Assign tags" })
        .clicked()
    {
        actions.push(Action::Assign(id, first.name.clone()));
    }
}

/// A source's anchor survey: its button, its progress, or where it put the anchors; then "Use" and
/// "Save".
fn survey_row(
    ui: &mut egui::Ui,
    devices: &UwbDevices,
    id: SourceId,
    src: &DeviceSource,
    actions: &mut Vec<Action>,
) {
    let again = match devices.anchor_survey(id) {
        Some(SurveyStatus::Running { progress, .. }) => {
            ui.add(egui::ProgressBar::new(progress as f32).text("surveying the anchors"));
            return;
        }
        Some(SurveyStatus::Done { result, .. }) => {
            match result {
                Ok(r) => {
                    for (a, name) in r.anchors.iter().zip(&src.setup.anchors.names) {
                        let p = a.position;
                        ui.label(format!(
                            "{name}: ({:.3}, {:.3}, {:.3}) m, residual {:.1} cm",
                            p.x,
                            p.y,
                            p.z,
                            a.residual_m * 100.0
                        ));
                    }
                    match &r.walk {
                        crate::calibrate::WalkOutcome::Refined(w) => {
                            ui.label(format!(
                                "refined by {} tags walked across {:.1} m",
                                w.tags, w.extent_m
                            ));
                        }
                        crate::calibrate::WalkOutcome::TooShort { seconds } => {
                            ui.label(format!(
                                "tags ranged three anchors for only {seconds:.1} s: not refined"
                            ));
                        }
                        crate::calibrate::WalkOutcome::Kept(_) => {
                            ui.label("a walk found no offsets: the three anchors' own ranges kept");
                        }
                        crate::calibrate::WalkOutcome::NoTags => {}
                    }
                    for o in &r.outliers {
                        ui.colored_label(
                            egui::Color32::from_rgb(230, 80, 60),
                            format!(
                                "{} – {}: measured {:.2} m, fitted {:.2} m",
                                o.a, o.b, o.measured_m, o.fitted_m
                            ),
                        );
                    }
                    use_and_save(
                        ui,
                        src,
                        actions,
                        Action::UseAnchors(id),
                        Action::SaveAnchors(id),
                    );
                }
                Err(e) => {
                    ui.label(format!("could not survey: {e}"));
                }
            }
            true
        }
        None => false,
    };
    if ui
        .button(if again {
            "Survey again"
        } else {
            "Survey anchors"
        })
        .clicked()
    {
        actions.push(Action::Survey(id));
    }
}

/// A source's placement check: its button, its progress, or what it found.
fn placement_row(
    ui: &mut egui::Ui,
    devices: &UwbDevices,
    id: SourceId,
    src: &DeviceSource,
    actions: &mut Vec<Action>,
) {
    let Some(first) = first_human_subject(src) else {
        return;
    };
    let again = match devices.placement_check(id) {
        Some(PlacementStatus::Running { subject, progress }) => {
            ui.add(
                egui::ProgressBar::new(progress as f32)
                    .text(format!("checking `{subject}`: stand still, arms hanging")),
            );
            return;
        }
        Some(PlacementStatus::Done { subject, result }) => {
            match result {
                Ok(r) if r.findings.is_empty() => {
                    ui.label(format!("`{subject}`: the tags sit where the setup says"));
                }
                Ok(r) => {
                    for f in &r.findings {
                        ui.colored_label(egui::Color32::from_rgb(230, 80, 60), f.to_string());
                    }
                }
                Err(e) => {
                    ui.label(format!("could not check `{subject}`: {e}"));
                }
            }
            true
        }
        None => false,
    };
    let label = if again {
        "Check again"
    } else {
        "Check placement"
    };
    if ui.button(label).clicked() {
        actions.push(Action::CheckPlacement(id, first.name.clone()));
    }
}
