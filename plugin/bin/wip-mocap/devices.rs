//! `wip-mocap devices`: what UWB hardware answers on the serial ports and the CDP multicast group.

pub(crate) fn run_devices(listen: f64) -> Result<(), String> {
    use wip_mocap::device::{self, SourceMessage};
    if !(listen > 0.0 && listen.is_finite()) {
        return Err(format!("--listen must be positive, got {listen}"));
    }
    let dur = std::time::Duration::from_secs_f64(listen);
    #[cfg(feature = "serial")]
    {
        let ports = device::serial::list_ports();
        if ports.is_empty() {
            println!("serial: no ports found");
        }
        for p in ports {
            println!("serial {p}: {}", device::serial::probe(&p, dur));
        }
    }
    #[cfg(not(feature = "serial"))]
    println!("serial: this build has no serial support (feature `serial`)");
    let uri = "cdp://239.255.76.67:7667";
    match device::open_source(uri, device::DEFAULT_CAPACITY) {
        Err(e) => println!("{uri}: {e}"),
        Ok(mut h) => {
            std::thread::sleep(dur.max(std::time::Duration::from_secs(1)));
            h.stop();
            let mut ids = std::collections::BTreeSet::new();
            for m in h.rx.try_iter() {
                if let SourceMessage::Sample(s) = m {
                    ids.insert(s.a);
                    ids.insert(s.b);
                }
            }
            let c = h.counters.snapshot();
            if c.packets == 0 {
                println!("{uri}: nothing heard");
            } else {
                println!(
                    "{uri}: {} packets ({} malformed) from devices {}",
                    c.packets,
                    c.malformed,
                    ids.into_iter().collect::<Vec<_>>().join(", ")
                );
            }
        }
    }
    Ok(())
}
