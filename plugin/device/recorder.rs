//! The recorder: any source to the recording format, without losing a sample.
//!
//! With a capture setup, device ids become node names (the site, or `subject.site` when the setup has several
//! subjects, and the anchor names) and the header carries the sites and anchor positions, so the file
//! replays without the setup. Without a setup the raw device ids are written and the header has no sites.
//! Samples between devices the setup does not know are still written, under their raw ids, and counted:
//! nothing recorded is lost. The file is flushed every quarter second, synced to the disk every second,
//! and flushed and synced at the end and when the stop
//! flag is raised (the CLI raises it on SIGINT/SIGTERM).

use super::setup::CaptureSetup;
use super::{DeviceSample, SourceHandle, SourceMessage, SourceStatus};
use crate::recording::{COLUMNS, MAGIC, write_row};
use std::collections::HashMap;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// When to stop recording (whichever comes first; the source finishing always stops).
#[derive(Clone, Debug, Default)]
pub struct StopWhen {
    /// After this many seconds of wall time.
    pub seconds: Option<f64>,
    /// After this many samples.
    pub samples: Option<u64>,
    /// When this flag is raised (signals).
    pub flag: Option<Arc<AtomicBool>>,
}

/// What a recording session did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordSummary {
    /// Samples written.
    pub samples: u64,
    /// Samples whose devices the setup does not know (written with raw ids).
    pub unmapped: u64,
    /// Status events seen (connects, disconnects, errors).
    pub events: Vec<String>,
    /// Why recording stopped.
    pub stopped_by: String,
}

/// The node names a capture setup gives to device ids.
pub fn setup_names(rig: &CaptureSetup) -> HashMap<String, String> {
    let mut m = HashMap::new();
    let many = rig.subjects.len() > 1;
    for s in &rig.subjects {
        for (site, id) in s.layout.site_names().iter().zip(&s.site_ids) {
            m.insert(
                id.clone(),
                if many {
                    format!("{}.{site}", s.name)
                } else {
                    site.clone()
                },
            );
        }
    }
    for (name, id) in rig.anchors.names.iter().zip(&rig.anchor_ids) {
        m.insert(id.clone(), name.clone());
    }
    m
}

/// Writes one sample under its node names (raw ids where the setup has none) and counts it.
fn write_sample(
    out: &mut impl Write,
    names: &HashMap<String, String>,
    with_setup: bool,
    s: &DeviceSample,
    sum: &mut RecordSummary,
) -> std::io::Result<()> {
    let (a, b) = (names.get(&s.a), names.get(&s.b));
    if with_setup && (a.is_none() || b.is_none()) {
        sum.unmapped += 1;
    }
    write_row(
        out,
        s.t,
        a.unwrap_or(&s.a),
        b.unwrap_or(&s.b),
        s.distance_m,
        s.quality,
    )?;
    sum.samples += 1;
    Ok(())
}

/// How often the recording reaches the disk (`fsync`), at most: a crash or a power cut loses no more.
pub const SYNC_INTERVAL: Duration = Duration::from_secs(1);

/// How long a source may deliver nothing before `record` reports it (once per silence).
pub const SILENCE_REPORT: Duration = Duration::from_secs(3);

/// Writes `source` to `out` until a stop condition holds. The file is flushed every quarter second,
/// synced to the disk every [`SYNC_INTERVAL`], and flushed and synced at the end. `report` hears, while it
/// happens, every status change of the source and every silence longer than [`SILENCE_REPORT`].
pub fn record(
    source: &mut SourceHandle,
    rig: Option<&CaptureSetup>,
    out: std::fs::File,
    stop: &StopWhen,
    meta: &[(String, String)],
    mut report: impl FnMut(&str),
) -> std::io::Result<RecordSummary> {
    let mut out = std::io::BufWriter::new(out);
    writeln!(out, "{MAGIC}")?;
    let names = rig.map(setup_names).unwrap_or_default();
    if let Some(rig) = rig {
        let many = rig.subjects.len() > 1;
        let sites: Vec<String> = rig
            .subjects
            .iter()
            .flat_map(|s| {
                s.layout
                    .site_names()
                    .into_iter()
                    .map(move |n| if many { format!("{}.{n}", s.name) } else { n })
            })
            .collect();
        writeln!(out, "# sites: {}", sites.join(","))?;
        let a: Vec<String> = rig
            .anchors
            .names
            .iter()
            .zip(rig.anchors.positions.iter().copied())
            .map(|(n, p)| format!("{n}={},{},{}", p.x, p.y, p.z))
            .collect();
        writeln!(out, "# anchors: {}", a.join(";"))?;
        let subj: Vec<String> = rig
            .subjects
            .iter()
            .map(|s| format!("{}:{}", s.name, s.layout.name))
            .collect();
        writeln!(out, "# subjects: {}", subj.join(","))?;
    }
    for (k, v) in meta {
        writeln!(out, "# {k}: {v}")?;
    }
    writeln!(out, "{COLUMNS}")?;
    let start = Instant::now();
    let mut last_flush = Instant::now();
    let mut last_sync = Instant::now();
    let mut sum = RecordSummary::default();
    let mut last_sample = Instant::now();
    let mut silence_reported = false;
    let stopped_by = loop {
        if let Some(f) = &stop.flag
            && f.load(Ordering::Relaxed)
        {
            break "signal".to_string();
        }
        if let Some(s) = stop.seconds
            && start.elapsed().as_secs_f64() >= s
        {
            break format!("{s} s elapsed");
        }
        if let Some(n) = stop.samples
            && sum.samples >= n
        {
            break format!("{n} samples");
        }
        match source.rx.recv_timeout(Duration::from_millis(20)) {
            Ok(SourceMessage::Sample(s)) => {
                write_sample(&mut out, &names, rig.is_some(), &s, &mut sum)?;
                last_sample = Instant::now();
                silence_reported = false;
            }
            Ok(SourceMessage::Status(st)) => {
                let event = format!("{st:?}");
                report(&event);
                sum.events.push(event);
                if st == SourceStatus::Finished {
                    break "source finished".into();
                }
            }
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                if !silence_reported && last_sample.elapsed() >= SILENCE_REPORT {
                    silence_reported = true;
                    let event = format!(
                        "no sample for {:.0} s ({} so far)",
                        last_sample.elapsed().as_secs_f64(),
                        sum.samples
                    );
                    report(&event);
                    sum.events.push(event);
                }
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break "source ended".into(),
        }
        if last_flush.elapsed() > Duration::from_millis(250) {
            out.flush()?;
            last_flush = Instant::now();
        }
        if last_sync.elapsed() > SYNC_INTERVAL {
            out.get_ref().sync_data()?;
            last_sync = Instant::now();
        }
    };
    // Whatever the source still holds is written too: a stop never drops queued samples (a sample-count
    // limit is exact, so it keeps none).
    source.stop();
    let drain: Vec<SourceMessage> = if stop.samples.is_some_and(|n| sum.samples >= n) {
        vec![]
    } else {
        source.rx.try_iter().collect()
    };
    for m in drain {
        if let SourceMessage::Sample(s) = m {
            write_sample(&mut out, &names, rig.is_some(), &s, &mut sum)?;
        }
    }
    out.flush()?;
    out.get_ref().sync_data()?;
    sum.stopped_by = stopped_by;
    Ok(sum)
}
