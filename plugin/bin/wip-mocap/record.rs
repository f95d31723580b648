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
    // A take is never replaced by accident: the file must be new unless --force says otherwise, and even
    // then the new take goes to a sibling `.part` file that replaces the old one only once it holds a
    // sample (a dead source, or a crash, leaves the old take as it was).
    let replacing = force && out.exists();
    let part = replacing.then(|| {
        let mut name = out.file_name().unwrap_or_default().to_os_string();
        name.push(".part");
        out.with_file_name(name)
    });
    let written = part.as_deref().unwrap_or(out);
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(written)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists if replacing => format!(
                "{} exists (a take that was cut short?); move it away before replacing {}",
                written.display(),
                out.display()
            ),
            std::io::ErrorKind::AlreadyExists => format!(
                "{} exists; pass --force to replace it, or choose another --out",
                out.display()
            ),
            _ => format!("{}: {e}", written.display()),
        })?;
    let meta = vec![("source".to_string(), uri.to_string())];
    let stop = recorder::StopWhen {
        seconds,
        samples,
        flag: Some(flag),
    };
    match &part {
        Some(part) => eprintln!(
            "recording {uri} to {} (Ctrl-C stops and flushes; it replaces {} when the take holds a sample)",
            part.display(),
            out.display()
        ),
        None => eprintln!(
            "recording {uri} to {} (Ctrl-C stops and flushes)",
            out.display()
        ),
    }
    let sum = recorder::record(&mut source, setup.as_ref(), file, &stop, &meta, |event| {
        if !event.starts_with("Connected") && !event.starts_with("Finished") {
            eprintln!("event: {event}");
        }
    })
    .map_err(|e| format!("{}: {e}", written.display()))?;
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
        let _ = std::fs::remove_file(written);
        return Err(format!(
            "{uri} delivered no sample (stopped by {}); nothing was written{}",
            sum.stopped_by,
            if replacing {
                format!(" and {} is as it was", out.display())
            } else {
                String::new()
            }
        ));
    }
    if let Some(part) = &part {
        std::fs::rename(part, out).map_err(|e| {
            format!(
                "the take is in {}, but it could not replace {}: {e}",
                part.display(),
                out.display()
            )
        })?;
    }
    Ok(())
}
