//! What `survey`, `assign` and `check` share: reading a source for some seconds.

use std::time::{Duration, Instant};
use wip_mocap::device::{DeviceSample, SourceHandle, SourceMessage, SourceStatus};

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
