//! UWB devices: sources, the capture setup (which device sits where), and the recorder.
//!
//! Every source (Ciholas CDP over UDP, Nooploop NLink over serial, text lines over serial, replays, the
//! simulator) runs on its own thread and sends [`SourceMessage`]s — range samples keyed by **device id** and
//! status events — over a bounded crossbeam channel. When the consumer falls behind, the oldest message is
//! dropped and counted ([`SourceCounters::dropped_overflow`]); a device thread never blocks and memory stays
//! bounded. A [`setup::CaptureSetup`] maps device ids onto subjects' sites and the anchors ([`setup::Router`]); the
//! [`crate::assemble::FrameAssembler`] then builds fixed-rate frames.
//!
//! Sources are opened from URIs ([`open_source`]):
//!
//! | URI | source |
//! |---|---|
//! | `cdp://239.255.76.67:7667?iface=192.168.1.10` | Ciholas CDP, multicast group joined on an interface (default 0.0.0.0) |
//! | `cdp://0.0.0.0:7667` | Ciholas CDP, unicast, on every interface (name one address to listen on it alone) |
//! | `cdp://…?from=10.0.0.7,10.0.0.8` | either, reading only packets from these senders (others are counted as foreign) |
//! | `nlink:///dev/ttyUSB0?baud=921600` | Nooploop LinkTrack NodeFrame3/5 (feature `serial`) |
//! | `serial:///dev/ttyACM0?baud=115200&self=A0` | text lines (`a,b,distance_m[,quality]` or Arduino DW1000 `from: … Range: … m`); `self` names the reporting board (feature `serial`) |
//! | `replay://FILE?speed=1` | a recording (CSV) or a raw CDP log (`.cdplog`); `speed=max` replays as fast as possible |
//! | `sim://MOTION.bvh?noise=paper&seed=0&layout=feet` | the simulator, paced in real time; `sim://demo` for the built-in walk |
//!
//! Time stamps are host receive times in seconds on one process-wide monotonic clock ([`clock`]), so samples
//! of different sources compare; replays keep the recorded times.

pub mod cdp;
pub mod nlink;
pub mod recorder;
pub mod replay;
#[cfg(feature = "serial")]
pub mod serial;
pub mod setup;
pub mod setup_file;
pub mod sim_source;
pub mod text;
pub mod uri;

pub use uri::{SourceSpec, open_source};

use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::Instant;

/// Seconds since the process-wide epoch of the device layer (monotonic).
pub fn clock() -> f64 {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    EPOCH.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// One range between two devices, before the capture setup maps ids to sites.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceSample {
    /// Time stamp, seconds ([`clock`] for live sources, the recorded time for replays).
    pub t: f64,
    /// First device id (CDP serial as `XX:XX:XXXX`, NLink id in decimal, or a text label).
    pub a: String,
    /// Second device id.
    pub b: String,
    /// Distance, metres.
    pub distance_m: f64,
    /// Quality in [0, 1] where the device reports one (1 otherwise).
    pub quality: f32,
    /// Received signal strength, dBm, where the device reports it.
    pub rssi_dbm: Option<f32>,
}

/// A status change of a source.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceStatus {
    /// The transport is open and reading.
    Connected,
    /// The transport went away (unplugged, closed); the source keeps trying to reopen it.
    Disconnected(String),
    /// A recoverable error (a malformed packet is counted, not reported here).
    Error(String),
    /// The source has nothing more to send (end of a replay or simulation).
    Finished,
}

/// What a source sends.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceMessage {
    /// A range sample.
    Sample(DeviceSample),
    /// A status change.
    Status(SourceStatus),
}

/// Counters a source keeps while it runs (read them at any time).
#[derive(Debug, Default)]
pub struct SourceCounters {
    /// Packets, frames or lines read from the transport.
    pub packets: AtomicU64,
    /// Samples decoded.
    pub samples: AtomicU64,
    /// Packets, frames or lines that could not be decoded (bad size, bad checksum, garbage).
    pub malformed: AtomicU64,
    /// Items of unknown type that were skipped.
    pub unknown_items: AtomicU64,
    /// Messages dropped because the consumer fell behind (the oldest go first).
    pub dropped_overflow: AtomicU64,
    /// Times the transport was reopened after a disconnect.
    pub reconnects: AtomicU64,
    /// Packets the transport lost on the way, as the gaps in a device's packet sequence numbers say (CDP;
    /// always 0 for transports without sequence numbers).
    pub lost_packets: AtomicU64,
    /// Packets from senders the source URI does not allow (CDP's `from=`), dropped unread.
    pub foreign_packets: AtomicU64,
}

impl SourceCounters {
    /// A plain copy of the counters.
    pub fn snapshot(&self) -> CounterSnapshot {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CounterSnapshot {
            packets: g(&self.packets),
            samples: g(&self.samples),
            malformed: g(&self.malformed),
            unknown_items: g(&self.unknown_items),
            dropped_overflow: g(&self.dropped_overflow),
            reconnects: g(&self.reconnects),
            lost_packets: g(&self.lost_packets),
            foreign_packets: g(&self.foreign_packets),
        }
    }
}

/// A copy of [`SourceCounters`] at one moment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CounterSnapshot {
    /// See [`SourceCounters::packets`].
    pub packets: u64,
    /// See [`SourceCounters::samples`].
    pub samples: u64,
    /// See [`SourceCounters::malformed`].
    pub malformed: u64,
    /// See [`SourceCounters::unknown_items`].
    pub unknown_items: u64,
    /// See [`SourceCounters::dropped_overflow`].
    pub dropped_overflow: u64,
    /// See [`SourceCounters::reconnects`].
    pub reconnects: u64,
    /// See [`SourceCounters::lost_packets`].
    pub lost_packets: u64,
    /// See [`SourceCounters::foreign_packets`].
    pub foreign_packets: u64,
}

/// Default capacity of a source's channel: a few seconds of a busy 30-tag system.
pub const DEFAULT_CAPACITY: usize = 65_536;

/// The sending side a source thread uses: never blocks; drops the oldest message when the channel is full.
#[derive(Clone)]
pub struct Outbox {
    tx: Sender<SourceMessage>,
    // A receiver clone lets the sender discard the oldest message itself.
    oldest: Receiver<SourceMessage>,
    counters: Arc<SourceCounters>,
    stop: Arc<AtomicBool>,
}

impl Outbox {
    /// Sends a message, dropping the oldest queued one if the channel is full. Returns false once the
    /// consumer is gone or a stop was requested, which tells the source thread to end.
    pub fn send(&self, msg: SourceMessage) -> bool {
        if self.stop.load(Ordering::Relaxed) {
            return false;
        }
        if let SourceMessage::Sample(_) = msg {
            self.counters.samples.fetch_add(1, Ordering::Relaxed);
        }
        let mut msg = msg;
        loop {
            match self.tx.try_send(msg) {
                Ok(()) => return true,
                Err(TrySendError::Disconnected(_)) => return false,
                Err(TrySendError::Full(m)) => {
                    if self.oldest.try_recv().is_ok() {
                        self.counters
                            .dropped_overflow
                            .fetch_add(1, Ordering::Relaxed);
                    }
                    msg = m;
                }
            }
        }
    }

    /// Sends a sample.
    pub fn sample(&self, s: DeviceSample) -> bool {
        self.send(SourceMessage::Sample(s))
    }

    /// Sends a status change.
    pub fn status(&self, s: SourceStatus) -> bool {
        self.send(SourceMessage::Status(s))
    }

    /// The source's counters.
    pub fn counters(&self) -> &SourceCounters {
        &self.counters
    }

    /// True once the handle asked the source to stop.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// A running source: its messages, counters, and a way to stop it.
pub struct SourceHandle {
    /// Where the source's messages arrive.
    pub rx: Receiver<SourceMessage>,
    /// Live counters.
    pub counters: Arc<SourceCounters>,
    /// The URI or description it was opened with.
    pub name: String,
    /// Pause, speed, seek and loop, for a replay of a recording (`None` for every other source).
    pub replay: Option<Arc<replay::ReplayControl>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SourceHandle {
    /// Starts `run` on its own thread with a channel of `capacity` messages.
    pub fn spawn(name: &str, capacity: usize, run: impl FnOnce(Outbox) + Send + 'static) -> Self {
        let (tx, rx) = crossbeam_channel::bounded(capacity.max(1));
        let counters = Arc::new(SourceCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let outbox = Outbox {
            tx,
            oldest: rx.clone(),
            counters: counters.clone(),
            stop: stop.clone(),
        };
        let thread = std::thread::Builder::new()
            .name(format!("uwb {name}"))
            .spawn(move || run(outbox))
            .expect("spawn a device thread");
        Self {
            rx,
            counters,
            name: name.to_string(),
            replay: None,
            stop,
            thread: Some(thread),
        }
    }

    /// Asks the source to stop and waits for its thread.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// True while the source thread runs.
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }
}

impl Drop for SourceHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_channel_drops_the_oldest_and_counts_it() {
        let h = SourceHandle::spawn("test", 4, |out| {
            for k in 0..10 {
                out.sample(DeviceSample {
                    t: k as f64,
                    a: "a".into(),
                    b: "b".into(),
                    distance_m: 1.0,
                    quality: 1.0,
                    rssi_dbm: None,
                });
            }
        });
        while h.is_running() {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let got: Vec<f64> =
            h.rx.try_iter()
                .filter_map(|m| {
                    if let SourceMessage::Sample(s) = m {
                        Some(s.t)
                    } else {
                        None
                    }
                })
                .collect();
        assert_eq!(got, vec![6.0, 7.0, 8.0, 9.0], "the newest survive");
        let c = h.counters.snapshot();
        assert_eq!((c.samples, c.dropped_overflow), (10, 6));
    }
}
