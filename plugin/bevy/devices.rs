//! [`UwbDevices`]: the UWB sources as an ECS resource, and the system that drains them.

use super::{MocapError, MocapSystems};
use crate::device::setup::{CaptureSetup, Router};
use crate::device::{
    CounterSnapshot, DEFAULT_CAPACITY, DeviceSample, SourceHandle, SourceMessage, SourceStatus,
};
use crate::motion::Clip;
use crate::pwd::node_names;
use crate::sim::{RangeSample, SimConfig, simulate};
use crate::skeleton::LayoutRegistry;
use bevy::prelude::*;
use std::collections::{BTreeMap, HashMap};

/// Identifies a source within [`UwbDevices`] (never reused).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Reflect)]
#[reflect(Debug, PartialEq, Hash)]
pub struct SourceId(pub u64);

/// A source's state as the app sees it.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceStatus {
    /// Opened, nothing heard yet.
    Starting,
    /// Reading.
    Connected,
    /// The transport went away; the source keeps trying to reopen it.
    Disconnected(String),
    /// The last recoverable error.
    Error(String),
    /// A replay or simulation ended.
    Finished,
}

/// One device-to-device link of a source.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkStats {
    /// Samples received.
    pub samples: u64,
    /// Sample rate (exponential moving average), Hz.
    pub rate_hz: f64,
    /// Time of the newest sample (the source's clock), seconds.
    pub last_t: f64,
    /// Quality of the newest sample, 0–1.
    pub quality: f32,
    /// Newest distance, metres.
    pub distance_m: f64,
}

impl LinkStats {
    /// Takes one more sample of the link: count, recent rate, newest time, quality and distance.
    fn observe(&mut self, s: &DeviceSample) {
        let dt = s.t - self.last_t;
        if self.samples > 0 && dt > 1e-6 {
            let inst = 1.0 / dt;
            self.rate_hz = if self.rate_hz == 0.0 {
                inst
            } else {
                0.9 * self.rate_hz + 0.1 * inst
            };
        }
        self.samples += 1;
        self.last_t = self.last_t.max(s.t);
        self.quality = s.quality;
        self.distance_m = s.distance_m;
    }
}

/// Where a source's samples come from.
enum Feed {
    /// A device thread (CDP, NLink, serial text, replay, real-time simulator).
    Thread(SourceHandle),
    /// A simulated motion released in step with the app's `Time` (samples stamped with motion time).
    Lockstep {
        samples: Vec<DeviceSample>,
        next: usize,
        started_at: Option<f64>,
    },
}

/// How many links between devices a setup does not name a [`DeviceSource`] keeps statistics for.
pub const MAX_OTHER_LINKS: usize = 256;

/// One source in [`UwbDevices`].
pub struct DeviceSource {
    /// The URI (or description) it was opened with.
    pub uri: String,
    /// The capture setup that maps its device ids onto subjects.
    pub setup: CaptureSetup,
    /// Its current status.
    pub status: DeviceStatus,
    /// Per link (device ids, sorted), its statistics: every link between devices the setup names, and
    /// up to [`MAX_OTHER_LINKS`] others.
    pub links: BTreeMap<(String, String), LinkStats>,
    /// Newest sample time on the source's clock, seconds.
    pub newest_t: Option<f64>,
    /// App time (`Time::elapsed_secs_f64`) of the newest sample.
    pub last_heard_app_s: Option<f64>,
    /// Transport counters (packets, malformed, dropped on overflow, reconnects).
    pub counters: CounterSnapshot,
    /// The capture setup file the source was opened from ([`super::WipMocapPlugin::from_setup_file`], or
    /// [`UwbDevices::set_setup_file`]): where [`UwbDevices::save_tag_assignment`] and
    /// [`UwbDevices::save_anchor_survey`] write by default.
    pub setup_file: Option<std::path::PathBuf>,
    /// Bumped whenever the setup changes while the source runs ([`UwbDevices::use_tag_assignment`],
    /// [`UwbDevices::use_anchor_survey`]): its subjects start afresh with it.
    pub(crate) setup_revision: u64,
    feed: Feed,
    router: Router,
    recorder: Option<TakeRecorder>,
    placement: Option<PlacementRun>,
    survey: Option<SurveyRun>,
    assignment: Option<AssignRun>,
    raised_hand: Option<RaisedHandRun>,
}

/// A calibration listening to a source's samples for a while, then solved: the placement check
/// ([`UwbDevices::start_placement_check`]), the tag assignment ([`UwbDevices::start_tag_assignment`]) or
/// the anchors' survey ([`UwbDevices::start_anchor_survey`]). It is solved on the frame whose samples pass
/// its seconds (in sample time; a source that stops before that leaves it running), once; the survey,
/// whose walk refinement takes a second or more, on a thread of its own.
struct Calibration<C, R> {
    /// The subject checked (empty for a survey).
    subject: String,
    seconds: f64,
    /// The sample time it started at (its first sample's).
    started_t: Option<f64>,
    /// Collecting: the samples so far; `None` once solved.
    collecting: Option<Box<C>>,
    /// Solving on a thread of its own: where its result comes.
    solving: Option<crossbeam_channel::Receiver<R>>,
    result: Option<R>,
}

impl<C, R> Calibration<C, R> {
    fn new(subject: &str, seconds: f64, collector: C) -> Self {
        Self {
            subject: subject.into(),
            seconds: if seconds.is_finite() {
                seconds.max(0.5)
            } else {
                5.0
            },
            started_t: None,
            collecting: Some(Box::new(collector)),
            solving: None,
            result: None,
        }
    }

    /// Feeds new samples with `add`; once its seconds have passed, hands the collector back (once).
    fn collect(
        &mut self,
        batch: &[DeviceSample],
        add: impl Fn(&mut C, &DeviceSample),
    ) -> Option<Box<C>> {
        let c = self.collecting.as_mut()?;
        for s in batch {
            let start = *self.started_t.get_or_insert(s.t);
            if s.t - start > self.seconds {
                return self.collecting.take();
            }
            add(c, s);
        }
        None
    }

    /// Feeds new samples with `add`, and solves with `solve` once its seconds have passed.
    fn feed(
        &mut self,
        batch: &[DeviceSample],
        add: impl Fn(&mut C, &DeviceSample),
        solve: impl FnOnce(&C) -> R,
    ) {
        if let Some(c) = self.collect(batch, add) {
            self.result = Some(solve(&c));
        }
    }

    /// Takes the result of a solve running on its own thread ([`Calibration::feed_in_background`]) once
    /// it is ready. Called every frame, samples or not: the source may have gone quiet meanwhile.
    fn receive(&mut self) {
        let Some(rx) = &self.solving else {
            return;
        };
        match rx.try_recv() {
            Ok(r) => {
                self.result = Some(r);
                self.solving = None;
            }
            Err(crossbeam_channel::TryRecvError::Empty) => {}
            // The solver thread panicked: nothing will come; the calibration stays running, as one
            // whose source stopped does.
            Err(crossbeam_channel::TryRecvError::Disconnected) => self.solving = None,
        }
    }

    /// As [`Calibration::feed`], but solves on a thread of its own, so the frame does not wait for it;
    /// [`Calibration::receive`] takes the result.
    fn feed_in_background(
        &mut self,
        batch: &[DeviceSample],
        add: impl Fn(&mut C, &DeviceSample),
        solve: impl FnOnce(C) -> R + Send + 'static,
    ) where
        C: Send + 'static,
        R: Send + 'static,
    {
        if self.solving.is_some() {
            return;
        }
        if let Some(c) = self.collect(batch, add) {
            let (tx, rx) = crossbeam_channel::bounded(1);
            std::thread::spawn(move || {
                // The receiver may be gone (the calibration replaced): nothing to tell.
                let _ = tx.send(solve(*c));
            });
            self.solving = Some(rx);
        }
    }

    /// Running (with its progress at sample time `newest_t`) or done.
    fn status(&self, newest_t: Option<f64>) -> CalibrationStatus<'_, R> {
        match &self.result {
            Some(result) => CalibrationStatus::Done {
                subject: &self.subject,
                result,
            },
            None => CalibrationStatus::Running {
                subject: &self.subject,
                progress: match (self.started_t, newest_t) {
                    _ if self.solving.is_some() => 1.0,
                    (Some(a), Some(b)) => ((b - a) / self.seconds).clamp(0.0, 1.0),
                    _ => 0.0,
                },
            },
        }
    }
}

type PlacementRun = Calibration<
    crate::calibrate::placement::PlacementCheck,
    Result<
        crate::calibrate::placement::PlacementReport,
        crate::calibrate::placement::PlacementError,
    >,
>;
type AssignRun = Calibration<
    (
        crate::calibrate::assign::TagAssigner,
        crate::skeleton::SensorLayout,
    ),
    Result<crate::calibrate::assign::Assignment, crate::calibrate::assign::AssignError>,
>;
/// The raised-hand prompt: the ranges while the right hand is held up, and the assignment it settles.
type RaisedHandRun = Calibration<
    (
        crate::calibrate::assign::TagAssigner,
        crate::calibrate::assign::Assignment,
    ),
    Result<crate::calibrate::assign::Assignment, crate::calibrate::assign::AssignError>,
>;
type SurveyRun = Calibration<
    crate::calibrate::survey::AnchorSurvey,
    Result<crate::calibrate::survey::SurveyResult, crate::calibrate::survey::SurveyError>,
>;

/// Where a calibration of a source stands ([`UwbDevices::placement_check`], [`UwbDevices::anchor_survey`]).
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationStatus<'a, R> {
    /// Collecting ranges.
    Running {
        /// The subject checked (empty for the anchors' survey).
        subject: &'a str,
        /// Share of its duration heard so far, 0 to 1.
        progress: f64,
    },
    /// Done: what it found, or why it could not.
    Done {
        /// The subject checked (empty for the anchors' survey).
        subject: &'a str,
        /// The result.
        result: &'a R,
    },
}

/// Where a source's placement check stands: its result is the report (no findings: the tags sit where
/// the setup says) or why the check could not be made.
pub type PlacementStatus<'a> = CalibrationStatus<
    'a,
    Result<
        crate::calibrate::placement::PlacementReport,
        crate::calibrate::placement::PlacementError,
    >,
>;

/// Where a source's tag assignment stands: its result says which tag sits on which site, each decision
/// with its confidence, or why it could not decide.
pub type AssignStatus<'a> = CalibrationStatus<
    'a,
    Result<crate::calibrate::assign::Assignment, crate::calibrate::assign::AssignError>,
>;

/// A source's finished, successful tag assignment: its subject and result.
fn finished_assignment(
    src: &DeviceSource,
) -> Result<(String, crate::calibrate::assign::Assignment), MocapError> {
    match src.assignment.as_ref() {
        Some(Calibration {
            subject,
            result: Some(Ok(a)),
            ..
        }) => Ok((subject.clone(), a.clone())),
        _ => Err(MocapError::NoResult {
            what: "tag assignment",
            uri: src.uri.clone(),
        }),
    }
}

/// A source's finished, successful anchor survey.
fn finished_survey(
    src: &DeviceSource,
) -> Result<crate::calibrate::survey::SurveyResult, MocapError> {
    match src.survey.as_ref().and_then(|r| r.result.as_ref()) {
        Some(Ok(r)) => Ok(r.clone()),
        _ => Err(MocapError::NoResult {
            what: "anchor survey",
            uri: src.uri.clone(),
        }),
    }
}

/// The setup file to save into: the one given, else the source's own.
fn setup_file_of(
    src: &DeviceSource,
    path: Option<&std::path::Path>,
) -> Result<std::path::PathBuf, MocapError> {
    path.map(std::path::Path::to_path_buf)
        .or_else(|| src.setup_file.clone())
        .ok_or_else(|| MocapError::NoSetupFile {
            uri: src.uri.clone(),
        })
}

/// Where a source's anchor survey stands: its result is the anchors' positions with their residuals, or
/// why they could not be solved.
pub type SurveyStatus<'a> = CalibrationStatus<
    'a,
    Result<crate::calibrate::survey::SurveyResult, crate::calibrate::survey::SurveyError>,
>;

/// A take being recorded from a source: one subject's routed ranges.
struct TakeRecorder {
    subject: usize,
    path: std::path::PathBuf,
    writer: Option<crate::recording::RecordingWriter<std::io::BufWriter<std::fs::File>>>,
    samples: u64,
    error: Option<std::io::Error>,
    flushed_at_s: f64,
}

impl TakeRecorder {
    fn write(&mut self, s: &RangeSample, now: f64) {
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        let mut r = w.write(s).map(|_| self.samples += 1);
        // What was recorded reaches the file within a second, whatever happens to the app after.
        if r.is_ok() && now - self.flushed_at_s >= 1.0 {
            self.flushed_at_s = now;
            r = w.flush();
        }
        if let Err(e) = r {
            self.error = Some(e);
            self.writer = None;
        }
    }

    fn finish(mut self) -> Result<(std::path::PathBuf, u64), MocapError> {
        let failed = match (self.error.take(), self.writer.take()) {
            (Some(e), _) => Some(e),
            (None, Some(w)) => w.finish().err(),
            (None, None) => None,
        };
        match failed {
            Some(source) => Err(MocapError::Io {
                path: self.path,
                source,
            }),
            None => Ok((self.path, self.samples)),
        }
    }
}

impl DeviceSource {
    /// After the setup changed while the source runs: its ids are routed anew, and its subjects set up
    /// again (the setup revision).
    fn setup_changed(&mut self) {
        self.router = Router::new(&self.setup);
        self.setup_revision += 1;
    }

    /// The age of a link's newest sample relative to the source's newest sample, seconds.
    pub fn link_age_s(&self, link: &LinkStats) -> f64 {
        self.newest_t.map_or(0.0, |n| (n - link.last_t).max(0.0))
    }

    /// The index of `subject` in the source's capture setup, or the error naming both.
    fn subject_index(&self, subject: &str) -> Result<usize, MocapError> {
        self.setup_subject(subject)
            .ok_or_else(|| MocapError::UnknownSubject {
                subject: subject.into(),
                uri: self.uri.clone(),
            })
    }

    /// Samples whose device ids the setup does not know, by id (the first
    /// [`crate::device::setup::MAX_UNKNOWN_IDS`] ids; the rest in [`DeviceSource::unknown_other`]).
    pub fn unknown_ids(&self) -> &BTreeMap<String, u64> {
        &self.router.unknown
    }

    /// Samples from unknown device ids beyond the ones [`DeviceSource::unknown_ids`] names.
    pub fn unknown_other(&self) -> u64 {
        self.router.unknown_other
    }

    /// Index of the setup's subject called `name`.
    pub fn setup_subject(&self, name: &str) -> Option<usize> {
        self.setup.subjects.iter().position(|s| s.name == name)
    }
}

/// The UWB sources of the app. Add and remove them at any time; [`super::MocapSubject`]s name them.
/// Reflected as a resource with nothing to inspect inside (its sources hold threads and channels).
#[derive(Resource, Default, Reflect)]
#[reflect(Resource)]
pub struct UwbDevices {
    #[reflect(ignore)]
    sources: BTreeMap<SourceId, DeviceSource>,
    next_id: u64,
    /// Routed samples of this frame, per (source, setup subject), for the reconstruction to take.
    #[reflect(ignore)]
    pub(crate) inbox: HashMap<(SourceId, usize), Vec<RangeSample>>,
    #[reflect(ignore)]
    removed: Vec<SourceId>,
}

impl UwbDevices {
    /// Opens a source URI (see [`crate::device`] for the schemes). The simulator implies its capture setup, and
    /// so does a recording whose header names its sites and anchors; other sources need
    /// [`UwbDevices::add_with_setup`].
    pub fn add(&mut self, uri: &str) -> Result<SourceId, MocapError> {
        let spec =
            crate::device::SourceSpec::parse(uri).map_err(|e| MocapError::Source(e.message))?;
        let setup = spec
            .implied_setup(&LayoutRegistry::default())
            .ok_or_else(|| MocapError::NeedsSetup { uri: uri.into() })?;
        self.add_with_setup(uri, setup)
    }

    /// Opens a source URI with a capture setup.
    pub fn add_with_setup(
        &mut self,
        uri: &str,
        setup: CaptureSetup,
    ) -> Result<SourceId, MocapError> {
        let handle =
            crate::device::open_source(uri, DEFAULT_CAPACITY).map_err(MocapError::Source)?;
        Ok(self.add_handle(handle, setup))
    }

    /// Adds an already running source.
    pub fn add_handle(&mut self, handle: SourceHandle, setup: CaptureSetup) -> SourceId {
        let uri = handle.name.clone();
        self.insert(uri, setup, Feed::Thread(handle))
    }

    /// Adds a simulated subject whose samples are released as the app's `Time` advances (deterministic
    /// under `TimeUpdateStrategy::ManualDuration`); sample times are the motion's own time. Device ids are
    /// the node names, routed by [`CaptureSetup::by_name`].
    pub fn add_simulated(&mut self, clip: &Clip, cfg: &SimConfig) -> SourceId {
        let mut clip = clip.clone();
        let c = cfg.anchors.centroid();
        clip.center_at(c.x, c.z);
        let names = node_names(&cfg.layout.site_names(), &cfg.anchors);
        let samples = simulate(&clip, cfg)
            .into_iter()
            .map(|s| DeviceSample {
                t: s.t,
                a: names[s.node_a as usize].clone(),
                b: names[s.node_b as usize].clone(),
                distance_m: s.distance_m,
                quality: s.quality,
                rssi_dbm: None,
            })
            .collect();
        let setup = CaptureSetup::by_name(cfg.layout.clone(), cfg.anchors.clone());
        self.insert(
            format!("simulated:{}", clip.name),
            setup,
            Feed::Lockstep {
                samples,
                next: 0,
                started_at: None,
            },
        )
    }

    fn insert(&mut self, uri: String, setup: CaptureSetup, feed: Feed) -> SourceId {
        let id = SourceId(self.next_id);
        self.next_id += 1;
        let router = Router::new(&setup);
        self.sources.insert(
            id,
            DeviceSource {
                uri,
                setup,
                status: DeviceStatus::Starting,
                links: BTreeMap::new(),
                newest_t: None,
                last_heard_app_s: None,
                counters: CounterSnapshot::default(),
                setup_file: None,
                setup_revision: 0,
                feed,
                router,
                recorder: None,
                placement: None,
                survey: None,
                assignment: None,
                raised_hand: None,
            },
        );
        id
    }

    /// Stops and removes a source (its thread is joined); subjects that used it are reported lost.
    pub fn remove(&mut self, id: SourceId) -> bool {
        let gone = self.sources.remove(&id).is_some();
        if gone {
            self.removed.push(id);
        }
        gone
    }

    /// The source with this id, or the error naming it.
    fn source(&self, id: SourceId) -> Result<&DeviceSource, MocapError> {
        self.sources.get(&id).ok_or(MocapError::UnknownSource(id))
    }

    /// The same, to change.
    fn source_mut(&mut self, id: SourceId) -> Result<&mut DeviceSource, MocapError> {
        self.sources
            .get_mut(&id)
            .ok_or(MocapError::UnknownSource(id))
    }

    /// Starts recording the ranges of `subject` (a subject of the source's capture setup) from `source` into
    /// a new recording at `path` (an existing file is never replaced). Its header names the subject's sites
    /// and the setup's anchors, so the take replays (`replay://`) and drives a rig (`wip-mocap drive
    /// --recording`) without a setup. What was recorded reaches the file within a second.
    pub fn start_recording(
        &mut self,
        source: SourceId,
        subject: &str,
        path: &std::path::Path,
    ) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        if let Some(rec) = &src.recorder {
            return Err(MocapError::AlreadyRecording {
                uri: src.uri.clone(),
                path: rec.path.clone(),
            });
        }
        let k = src.subject_index(subject)?;
        let io = |source| MocapError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(io)?;
        let layout = &src.setup.subjects[k].layout;
        let nodes = node_names(&layout.site_names(), &src.setup.anchors);
        let writer = crate::recording::RecordingWriter::new(
            std::io::BufWriter::new(file),
            nodes,
            layout.sites.len(),
            Some(&src.setup.anchors),
            &[
                ("source".to_string(), src.uri.clone()),
                ("subject".to_string(), subject.to_string()),
            ],
        )
        .map_err(io)?;
        src.recorder = Some(TakeRecorder {
            subject: k,
            path: path.to_path_buf(),
            writer: Some(writer),
            samples: 0,
            error: None,
            flushed_at_s: f64::NEG_INFINITY,
        });
        Ok(())
    }

    /// Stops a source's recording and closes the file: its path and how many samples it holds, or the
    /// error that stopped the writing (the rows before it are in the file). `None` when it was not recording.
    pub fn stop_recording(
        &mut self,
        source: SourceId,
    ) -> Option<Result<(std::path::PathBuf, u64), MocapError>> {
        let rec = self.sources.get_mut(&source)?.recorder.take()?;
        Some(rec.finish())
    }

    /// Starts a standing placement check of `subject` (a subject of the source's capture setup, a human
    /// layout) over the next `seconds` of the source's ranges: the performer stands still, upright, arms
    /// hanging; the check ([`crate::calibrate::placement`]) then says whether a pair of tags is swapped, a
    /// tag sits off its place or loose, or a link is dead. Poll [`UwbDevices::placement_check`]; a new
    /// check replaces a finished one.
    pub fn start_placement_check(
        &mut self,
        source: SourceId,
        subject: &str,
        seconds: f64,
    ) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let k = src.subject_index(subject)?;
        let s = &src.setup.subjects[k];
        let check = crate::calibrate::placement::PlacementCheck::new(
            &s.layout,
            &s.site_ids,
            src.setup.anchors.clone(),
            &src.setup.anchor_ids,
        )?;
        src.placement = Some(Calibration::new(subject, seconds, check));
        Ok(())
    }

    /// The placement check of a source, running or done; `None` when none was started.
    pub fn placement_check(&self, source: SourceId) -> Option<PlacementStatus<'_>> {
        let src = self.sources.get(&source)?;
        Some(src.placement.as_ref()?.status(src.newest_t))
    }

    /// Starts surveying the source's anchors from the ranges they measure to each other over the next
    /// `seconds` ([`crate::calibrate::survey`]: anchor 0 at the origin, +X towards anchor 1, the floor
    /// through the first three; with four or more, every further anchor's height solved). The anchors
    /// must range each other (CDP and NLink anchors can; the simulator with `anchor_ranges=1`). Where a
    /// performer wearing tags walks through the capture area meanwhile, the tags' ranges refine the
    /// result ([`crate::calibrate::WalkOutcome`]). It is solved on a thread of its own (a walk's fit takes
    /// a second or more), `Running` at progress 1 meanwhile. Poll [`UwbDevices::anchor_survey`]; a new
    /// survey replaces a finished one.
    pub fn start_anchor_survey(
        &mut self,
        source: SourceId,
        seconds: f64,
    ) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let survey = crate::calibrate::survey::AnchorSurvey::new(src.setup.anchor_ids.clone());
        src.survey = Some(Calibration::new("", seconds, survey));
        Ok(())
    }

    /// Starts deciding which of the source's tags sits on which site of `subject` (a subject of its capture
    /// setup, whose `layout` is `feet`, `knees` or a quadruped's six tags; its device ids may be unknown yet)
    /// from the next `seconds` of ordinary movement with a few steps forwards ([`crate::calibrate::assign`]).
    /// Every tag that ranges the setup's anchors takes part. Poll [`UwbDevices::tag_assignment`].
    pub fn start_tag_assignment(
        &mut self,
        source: SourceId,
        subject: &str,
        seconds: f64,
    ) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let k = src.subject_index(subject)?;
        let assigner = crate::calibrate::assign::TagAssigner::new(
            src.setup.anchors.clone(),
            src.setup.anchor_ids.clone(),
        );
        let layout = src.setup.subjects[k].layout.clone();
        src.assignment = Some(Calibration::new(subject, seconds, (assigner, layout)));
        Ok(())
    }

    /// After a tag assignment unsure of the pelvis or of left and right (a hand resting by the hip, a
    /// performer who never walked: [`crate::calibrate::assign::Assignment::needs_prompt`]), listens for
    /// `seconds` ([`crate::calibrate::assign::RAISED_HAND_S`] is enough) while the performer does as
    /// [`crate::calibrate::assign::PROMPT`] says, and settles them
    /// ([`crate::calibrate::assign::Assignment::settle_by_raised_hand`]): the assignment's result is
    /// replaced by the settled one. Poll
    /// [`UwbDevices::raised_hand`]; an error when no assignment has finished.
    pub fn start_raised_hand(&mut self, source: SourceId, seconds: f64) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let (subject, assignment) = finished_assignment(src)?;
        let raised = crate::calibrate::assign::TagAssigner::new(
            src.setup.anchors.clone(),
            src.setup.anchor_ids.clone(),
        );
        src.raised_hand = Some(Calibration::new(&subject, seconds, (raised, assignment)));
        Ok(())
    }

    /// The raised-hand prompt of a source, running or done (its result: the settled assignment, or why no
    /// hand was seen raised); `None` when none was started.
    pub fn raised_hand(&self, source: SourceId) -> Option<AssignStatus<'_>> {
        let src = self.sources.get(&source)?;
        Some(src.raised_hand.as_ref()?.status(src.newest_t))
    }

    /// Uses the source's finished tag assignment from now on: the subject's device ids become the
    /// assigned ones, and the source's subjects start afresh with them (a swapped pair corrected while the
    /// app runs). Nothing is written to a file ([`UwbDevices::save_tag_assignment`] does that).
    pub fn use_tag_assignment(&mut self, source: SourceId) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let (subject, assignment) = finished_assignment(src)?;
        let k = src.subject_index(&subject)?;
        let s = &mut src.setup.subjects[k];
        for (site, id) in s.layout.site_names().iter().zip(s.site_ids.iter_mut()) {
            if let Some(tag) = assignment.tag_of(site) {
                *id = tag.to_string();
            }
        }
        src.setup_changed();
        Ok(())
    }

    /// Uses the source's finished anchor survey from now on: the setup's anchors move to the surveyed
    /// positions, and the source's subjects start afresh with them.
    pub fn use_anchor_survey(&mut self, source: SourceId) -> Result<(), MocapError> {
        let src = self.source_mut(source)?;
        let result = finished_survey(src)?;
        let positions: Vec<glam::DVec3> = result.anchors.iter().map(|a| a.position).collect();
        let mut anchors = src.setup.anchors.clone();
        anchors.positions = positions;
        anchors
            .validate()
            .map_err(|e| MocapError::Source(format!("{}: the surveyed anchors: {e}", src.uri)))?;
        src.setup.anchors = anchors;
        src.setup_changed();
        Ok(())
    }

    /// Writes the source's finished tag assignment into a capture setup file as its subject's `sites`
    /// (`path`, or the file the source was opened from: [`DeviceSource::setup_file`]), keeping the file's
    /// comments and layout ([`crate::device::setup_file`]). Returns the file written.
    pub fn save_tag_assignment(
        &self,
        source: SourceId,
        path: Option<&std::path::Path>,
    ) -> Result<std::path::PathBuf, MocapError> {
        let src = self.source(source)?;
        let (subject, assignment) = finished_assignment(src)?;
        let path = setup_file_of(src, path)?;
        let mut file = crate::device::setup_file::SetupFile::read(&path)?;
        file.set_subject_sites(Some(&subject), &assignment)?;
        file.save("assigned", crate::device::setup_file::SetupCheck::Setup)?;
        Ok(path)
    }

    /// Writes the source's finished anchor survey into a capture setup file as its anchors' positions
    /// (`path`, or [`DeviceSource::setup_file`]), keeping the file's comments and layout. Returns the file
    /// written.
    pub fn save_anchor_survey(
        &self,
        source: SourceId,
        path: Option<&std::path::Path>,
    ) -> Result<std::path::PathBuf, MocapError> {
        let src = self.source(source)?;
        let result = finished_survey(src)?;
        let path = setup_file_of(src, path)?;
        let mut file = crate::device::setup_file::SetupFile::read(&path)?;
        file.set_anchor_positions(&result)?;
        file.save("surveyed", crate::device::setup_file::SetupCheck::Anchors)?;
        Ok(path)
    }

    /// Names the capture setup file a source's calibrations are saved into by default.
    pub fn set_setup_file(
        &mut self,
        source: SourceId,
        path: impl Into<std::path::PathBuf>,
    ) -> Result<(), MocapError> {
        self.source_mut(source)?.setup_file = Some(path.into());
        Ok(())
    }

    /// The tag assignment of a source, running or done; `None` when none was started.
    pub fn tag_assignment(&self, source: SourceId) -> Option<AssignStatus<'_>> {
        let src = self.sources.get(&source)?;
        Some(src.assignment.as_ref()?.status(src.newest_t))
    }

    /// The anchor survey of a source, running or done; `None` when none was started.
    pub fn anchor_survey(&self, source: SourceId) -> Option<SurveyStatus<'_>> {
        let src = self.sources.get(&source)?;
        Some(src.survey.as_ref()?.status(src.newest_t))
    }

    /// Where a source is recording to and how many samples are in the take so far.
    pub fn recording(&self, source: SourceId) -> Option<(&std::path::Path, u64)> {
        let rec = self.sources.get(&source)?.recorder.as_ref()?;
        Some((rec.path.as_path(), rec.samples))
    }

    /// Pause, speed, seek and loop of a source that replays a recording (`replay://TAKE.csv`).
    pub fn replay(&self, id: SourceId) -> Option<&crate::device::replay::ReplayControl> {
        match &self.sources.get(&id)?.feed {
            Feed::Thread(h) => h.replay.as_deref(),
            Feed::Lockstep { .. } => None,
        }
    }

    /// A source.
    pub fn get(&self, id: SourceId) -> Option<&DeviceSource> {
        self.sources.get(&id)
    }

    /// Every source, by id.
    pub fn iter(&self) -> impl Iterator<Item = (SourceId, &DeviceSource)> {
        self.sources.iter().map(|(k, v)| (*k, v))
    }

    /// Number of sources.
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    /// True when there are no sources.
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }
}

/// A source opened and was heard from. Written as a message and triggered as an event (for observers).
#[derive(Message, Event, Debug, Clone, PartialEq)]
pub struct DeviceConnected {
    /// The source.
    pub source: SourceId,
    /// Its URI.
    pub uri: String,
}

/// A source lost its transport (unplugged, closed) or was removed. Written as a message and triggered as an
/// event (for observers).
#[derive(Message, Event, Debug, Clone, PartialEq)]
pub struct DeviceDisconnected {
    /// The source.
    pub source: SourceId,
    /// Why.
    pub reason: String,
}

/// A source reported an error. Written as a message and triggered as an event (for observers); the same
/// error from the same source is reported at most once a second.
#[derive(Message, Event, Debug, Clone, PartialEq)]
pub struct DeviceError {
    /// The source.
    pub source: SourceId,
    /// The message.
    pub message: String,
}

/// Adds [`UwbDevices`], the device messages and `read_devices`.
pub struct MocapDevicesPlugin;

impl Plugin for MocapDevicesPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.init_resource::<UwbDevices>()
            .register_type::<UwbDevices>()
            .add_message::<DeviceConnected>()
            .add_message::<DeviceDisconnected>()
            .add_message::<DeviceError>()
            .add_systems(PreUpdate, read_devices.in_set(MocapSystems::ReadDevices));
    }
}

/// Messages one source produced this frame, applied after the borrow of the source ends.
enum Note {
    Connected,
    Disconnected(String),
    Error(String),
}

fn read_devices(
    time: Res<Time>,
    mut devices: ResMut<UwbDevices>,
    mut connected: MessageWriter<DeviceConnected>,
    mut disconnected: MessageWriter<DeviceDisconnected>,
    mut errors: MessageWriter<DeviceError>,
    mut commands: Commands,
    mut last_error: Local<HashMap<SourceId, (String, f64)>>,
) {
    let now = time.elapsed_secs_f64();
    let devices = &mut *devices;
    devices.inbox.clear();
    for id in devices.removed.drain(..) {
        let e = DeviceDisconnected {
            source: id,
            reason: "removed".into(),
        };
        commands.trigger(e.clone());
        disconnected.write(e);
        last_error.remove(&id);
    }
    for (&id, src) in devices.sources.iter_mut() {
        let mut notes = Vec::new();
        let mut batch: Vec<DeviceSample> = Vec::new();
        match &mut src.feed {
            Feed::Thread(h) => {
                // A bounded drain per frame: a flooding source cannot stall the frame; the rest waits in
                // its bounded channel, where the oldest is dropped and counted.
                for msg in h.rx.try_iter().take(200_000) {
                    match msg {
                        SourceMessage::Sample(s) => batch.push(s),
                        SourceMessage::Status(SourceStatus::Connected) => {
                            notes.push(Note::Connected)
                        }
                        SourceMessage::Status(SourceStatus::Disconnected(why)) => {
                            notes.push(Note::Disconnected(why))
                        }
                        SourceMessage::Status(SourceStatus::Error(e)) => notes.push(Note::Error(e)),
                        SourceMessage::Status(SourceStatus::Finished) => {
                            src.status = DeviceStatus::Finished
                        }
                    }
                }
                src.counters = h.counters.snapshot();
            }
            Feed::Lockstep {
                samples,
                next,
                started_at,
            } => {
                let t0 = *started_at.get_or_insert_with(|| {
                    notes.push(Note::Connected);
                    now
                });
                let clip_t = now - t0;
                while *next < samples.len() && samples[*next].t <= clip_t + 1e-9 {
                    batch.push(samples[*next].clone());
                    *next += 1;
                }
                if *next == samples.len() {
                    src.status = DeviceStatus::Finished;
                }
                src.counters.samples = *next as u64;
            }
        }
        for n in notes {
            match n {
                Note::Connected => {
                    src.status = DeviceStatus::Connected;
                    let e = DeviceConnected {
                        source: id,
                        uri: src.uri.clone(),
                    };
                    commands.trigger(e.clone());
                    connected.write(e);
                }
                Note::Disconnected(why) => {
                    src.status = DeviceStatus::Disconnected(why.clone());
                    let e = DeviceDisconnected {
                        source: id,
                        reason: why,
                    };
                    commands.trigger(e.clone());
                    disconnected.write(e);
                }
                Note::Error(e) => {
                    src.status = DeviceStatus::Error(e.clone());
                    // A source repeating one error (a flood of bad packets) is reported once a second.
                    let repeated = last_error
                        .get(&id)
                        .is_some_and(|(m, at)| *m == e && now - at < 1.0);
                    if !repeated {
                        last_error.insert(id, (e.clone(), now));
                        let ev = DeviceError {
                            source: id,
                            message: e,
                        };
                        commands.trigger(ev.clone());
                        errors.write(ev);
                    }
                }
            }
        }
        if let Some(run) = src.survey.as_mut() {
            run.receive();
        }
        if batch.is_empty() {
            continue;
        }
        src.last_heard_app_s = Some(now);
        if let Some(run) = src.placement.as_mut() {
            run.feed(
                &batch,
                |c, s| c.add(s.t, &s.a, &s.b, s.distance_m, s.quality),
                |c| c.check(&crate::calibrate::placement::PlacementOptions::default()),
            );
        }
        if let Some(run) = src.assignment.as_mut() {
            run.feed(
                &batch,
                |(c, _), s| c.add(s.t, &s.a, &s.b, s.distance_m),
                |(c, layout)| c.assign(layout),
            );
        }
        if let Some(run) = src.raised_hand.as_mut() {
            run.feed(
                &batch,
                |(c, _), s| c.add(s.t, &s.a, &s.b, s.distance_m),
                |(c, before)| before.clone().settle_by_raised_hand(c).map(|(a, _)| a),
            );
            // A settled assignment replaces the one in doubt.
            if let Some(CalibrationStatus::Done {
                result: Ok(settled),
                ..
            }) = src.raised_hand.as_ref().map(|r| r.status(None))
                && let Some(run) = src.assignment.as_mut()
                && run
                    .result
                    .as_ref()
                    .is_some_and(|r| r.as_ref() != Ok(settled))
            {
                run.result = Some(Ok(settled.clone()));
            }
        }
        if let Some(run) = src.survey.as_mut() {
            run.feed_in_background(
                &batch,
                |c, s| {
                    c.add(s.t, &s.a, &s.b, s.distance_m);
                },
                |c| c.solve(&crate::calibrate::survey::SurveyOptions::default()),
            );
        }
        for s in &batch {
            src.newest_t = Some(src.newest_t.map_or(s.t, |t: f64| t.max(s.t)));
            let key = if s.a <= s.b {
                (s.a.clone(), s.b.clone())
            } else {
                (s.b.clone(), s.a.clone())
            };
            // Links between devices the setup does not name are kept only up to a bound (forged ids).
            let tracked = src.links.contains_key(&key)
                || (src.router.knows(&s.a) && src.router.knows(&s.b))
                || src.links.len() < MAX_OTHER_LINKS;
            if tracked {
                src.links
                    .entry(key)
                    .or_insert(LinkStats {
                        samples: 0,
                        rate_hz: 0.0,
                        last_t: s.t,
                        quality: s.quality,
                        distance_m: s.distance_m,
                    })
                    .observe(s);
            }
            let inbox = &mut devices.inbox;
            let recorder = &mut src.recorder;
            src.router.route(s, |subject, r| {
                if let Some(rec) = recorder.as_mut()
                    && rec.subject == subject
                {
                    rec.write(&r, now);
                }
                inbox.entry((id, subject)).or_default().push(r)
            });
        }
    }
}
