//! Serial-port sources (feature `serial`): Nooploop NLink and text lines, with reconnection.
//!
//! The port is opened by path; when it disappears (unplugged, or the pseudo-terminal closed) the source
//! reports [`SourceStatus::Disconnected`] and keeps trying to reopen the same path every 200 ms, reporting
//! [`SourceStatus::Connected`] again when it is back — so a stable path such as `/dev/serial/by-id/…`
//! survives re-plugging.

use super::nlink::NLinkDecoder;
use super::text::{LineSplitter, parse_line};
use super::{Outbox, SourceHandle, SourceStatus, clock};
use std::io::Read;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// What the bytes on the port are.
#[derive(Clone, Debug, PartialEq)]
pub enum SerialProtocol {
    /// Nooploop LinkTrack NodeFrame3/5.
    NLink,
    /// Text lines; `self_id` names the board for the Arduino format.
    Text {
        /// The reporting board's id.
        self_id: String,
    },
}

/// A serial source's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SerialConfig {
    /// Device path.
    pub path: String,
    /// Baud rate.
    pub baud: u32,
    /// Framing.
    pub protocol: SerialProtocol,
}

/// Starts a serial source.
pub fn spawn(name: &str, cfg: SerialConfig, capacity: usize) -> SourceHandle {
    SourceHandle::spawn(name, capacity, move |out| run(out, cfg))
}

fn run(out: Outbox, cfg: SerialConfig) {
    let mut ever_connected = false;
    let mut reported_down = false;
    while !out.stopping() {
        let port = serialport::new(&cfg.path, cfg.baud)
            .timeout(Duration::from_millis(50))
            .open();
        let mut port = match port {
            Ok(p) => p,
            Err(e) => {
                if !reported_down
                    && !out.status(SourceStatus::Disconnected(format!("{}: {e}", cfg.path)))
                {
                    return;
                }
                reported_down = true;
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
        };
        if ever_connected {
            out.counters().reconnects.fetch_add(1, Ordering::Relaxed);
        }
        ever_connected = true;
        if !out.status(SourceStatus::Connected) {
            return;
        }
        let mut nlink = NLinkDecoder::new();
        let mut lines = LineSplitter::default();
        let mut buf = [0u8; 4096];
        let reason = loop {
            if out.stopping() {
                return;
            }
            match port.read(&mut buf) {
                Ok(0) => break "end of stream".to_string(),
                Ok(n) => {
                    let t = clock();
                    let c = out.counters();
                    let mut alive = true;
                    match &cfg.protocol {
                        SerialProtocol::NLink => {
                            let (f0, m0) = (nlink.frames, nlink.malformed);
                            nlink.push(&buf[..n], |row| {
                                for s in row.samples(t) {
                                    alive &= out.sample(s);
                                }
                            });
                            c.packets.fetch_add(nlink.frames - f0, Ordering::Relaxed);
                            c.malformed
                                .fetch_add(nlink.malformed - m0, Ordering::Relaxed);
                        }
                        SerialProtocol::Text { self_id } => {
                            let r0 = lines.rejected;
                            lines.push(&buf[..n], |line| {
                                c.packets.fetch_add(1, Ordering::Relaxed);
                                match parse_line(line, t, self_id) {
                                    Ok(s) => alive &= out.sample(s),
                                    Err(_) => {
                                        c.malformed.fetch_add(1, Ordering::Relaxed);
                                    }
                                }
                            });
                            c.malformed
                                .fetch_add(lines.rejected - r0, Ordering::Relaxed);
                        }
                    }
                    if !alive {
                        return;
                    }
                }
                Err(e)
                    if e.kind() == std::io::ErrorKind::TimedOut
                        || e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) => break e.to_string(),
            }
        };
        drop(port);
        if !out.status(SourceStatus::Disconnected(format!(
            "{}: {reason}",
            cfg.path
        ))) {
            return;
        }
        reported_down = true;
    }
}

/// The serial ports the system lists.
pub fn list_ports() -> Vec<String> {
    serialport::available_ports()
        .map(|v| v.into_iter().map(|p| p.port_name).collect())
        .unwrap_or_default()
}

/// Listens on a port for `listen` at NLink's and at the text boards' usual rates and says what answered.
pub fn probe(path: &str, listen: Duration) -> String {
    let mut findings = Vec::new();
    for (baud, what) in [(921_600u32, "nlink"), (115_200, "text")] {
        let mut port = match serialport::new(path, baud)
            .timeout(Duration::from_millis(50))
            .open()
        {
            Ok(p) => p,
            Err(e) => return format!("cannot open: {e}"),
        };
        let start = std::time::Instant::now();
        let mut nl = NLinkDecoder::new();
        let mut sp = LineSplitter::default();
        let mut good_lines = 0;
        let mut buf = [0u8; 4096];
        while start.elapsed() < listen {
            if let Ok(n) = port.read(&mut buf) {
                nl.push(&buf[..n], |_| {});
                sp.push(&buf[..n], |l| {
                    good_lines += parse_line(l, 0.0, "self").is_ok() as usize
                });
            }
        }
        if what == "nlink" && nl.frames > 0 {
            findings.push(format!(
                "NLink at {baud} baud ({} frames in {:.1} s)",
                nl.frames,
                listen.as_secs_f64()
            ));
        }
        if what == "text" && good_lines > 0 {
            findings.push(format!(
                "text ranges at {baud} baud ({good_lines} lines in {:.1} s)",
                listen.as_secs_f64()
            ));
        }
    }
    if findings.is_empty() {
        "no UWB data heard".into()
    } else {
        findings.join("; ")
    }
}
