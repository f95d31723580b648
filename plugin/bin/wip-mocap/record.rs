//! `wip-mocap record`: any source URI → a recording, without losing a sample.

use std::path::Path;
use wip_mocap::skeleton::LayoutRegistry;

pub(crate) fn run_record(
    uri: &str,
    setup: Option<&Path>,
    out: &Path,
    seconds: Option<f64>,
    samples: Option<u64>,
    force: bool,
) -> Result<(), String> {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use wip_mocap::device::{self, SourceSpec, recorder, setup::CaptureSetup};
    if let Some(s) = seconds
        && !(s > 0.0 && s.is_finite())
    {
        return Err(format!("--seconds must be positive, got {s}"));
    }
    let layouts = LayoutRegistry::default();
    let spec = SourceSpec::parse(uri)?;
    let setup = match setup {
        Some(p) => Some(CaptureSetup::read(p, &layouts).map_err(|e| e.to_string())?),
        None => spec.implied_setup(&layouts),
    };
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone())
            .map_err(|e| format!("cannot install the signal handler: {e}"))?;
    }
    let mut source = device::open_source(uri, device::DEFAULT_CAPACITY)?;
    // A take is never replaced by accident: the file must be new unless --force says otherwise.
    let file = if force {
        std::fs::File::create(out)
    } else {
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(out)
    }
    .map_err(|e| match e.kind() {
        std::io::ErrorKind::AlreadyExists => format!(
            "{} exists; pass --force to replace it, or choose another --out",
            out.display()
        ),
        _ => format!("{}: {e}", out.display()),
    })?;
    let meta = vec![("source".to_string(), uri.to_string())];
    let stop = recorder::StopWhen {
        seconds,
        samples,
        flag: Some(flag),
    };
    eprintln!(
        "recording {uri} to {} (Ctrl-C stops and flushes)",
        out.display()
    );
    let sum = recorder::record(&mut source, setup.as_ref(), file, &stop, &meta, |event| {
        if !event.starts_with("Connected") && !event.starts_with("Finished") {
            eprintln!("event: {event}");
        }
    })
    .map_err(|e| format!("{}: {e}", out.display()))?;
    let c = source.counters.snapshot();
    eprintln!(
        "wrote {} samples to {} (stopped by {}); source: {} packets, {} malformed, {} unknown items, {} dropped by overflow, {} reconnects, {} lost in transit, {} from senders not allowed",
        sum.samples,
        out.display(),
        sum.stopped_by,
        c.packets,
        c.malformed,
        c.unknown_items,
        c.dropped_overflow,
        c.reconnects,
        c.lost_packets,
        c.foreign_packets
    );
    if setup.is_some() && sum.unmapped > 0 {
        eprintln!(
            "warning: {} samples came from devices the capture setup does not name (written with their raw ids)",
            sum.unmapped
        );
    }
    if sum.samples == 0 {
        // A header without a sample is not a take: say so, and do not leave it behind.
        let _ = std::fs::remove_file(out);
        return Err(format!(
            "{uri} delivered no sample (stopped by {}); nothing was written",
            sum.stopped_by
        ));
    }
    Ok(())
}
