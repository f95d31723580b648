//! Source URIs (see the table in [`super`]) and opening them.

use super::cdp::{self, CdpConfig};
use super::replay::{self, Pace};
use super::setup::CaptureSetup;
use super::{SourceHandle, sim_source};
use crate::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh, load_clip};
use crate::sim::{NoiseModel, SimConfig};
use crate::skeleton::{Anchors, LayoutRegistry, SensorLayout};
use std::collections::BTreeMap;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::PathBuf;

/// A parsed source URI.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    /// `cdp://ADDR:PORT[?iface=IP]`.
    Cdp(CdpConfig),
    /// `nlink://PATH[?baud=N]`.
    NLink {
        /// Serial device path.
        path: String,
        /// Baud rate (default 921600).
        baud: u32,
    },
    /// `serial://PATH[?baud=N&self=ID]`.
    Text {
        /// Serial device path.
        path: String,
        /// Baud rate (default 115200).
        baud: u32,
        /// Id of the board itself, for the Arduino line format (default `self`).
        self_id: String,
    },
    /// `replay://FILE[?speed=1|max]`.
    Replay {
        /// The recording (`.csv`) or raw CDP log (`.cdplog`).
        path: PathBuf,
        /// Pacing.
        pace: Pace,
    },
    /// `sim://MOTION.bvh|demo[?noise=paper&seed=0&layout=feet&spacing=3&speed=1&anchor_ranges=0]`.
    Sim {
        /// The motion, or `None` for the built-in demo walk.
        motion: Option<PathBuf>,
        /// Noise model.
        noise: NoiseModel,
        /// Seed.
        seed: u64,
        /// Layout name.
        layout: String,
        /// Anchor spacing, metres.
        spacing: f64,
        /// Pacing.
        pace: Pace,
        /// Whether the anchors also range each other, as anchors that can survey themselves do
        /// (`anchor_ranges=1`; [`crate::sim::simulate_anchor_ranges`]).
        anchor_ranges: bool,
    },
}

fn query(uri: &str, q: &str, allowed: &[&str]) -> Result<BTreeMap<String, String>, String> {
    let mut m = BTreeMap::new();
    for kv in q.split('&').filter(|s| !s.is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| format!("{uri}: query item `{kv}` is not key=value"))?;
        if !allowed.contains(&k) {
            return Err(format!(
                "{uri}: unknown option `{k}`; this source takes {}",
                if allowed.is_empty() {
                    "none".to_string()
                } else {
                    allowed.join(", ")
                }
            ));
        }
        m.insert(k.to_string(), v.to_string());
    }
    Ok(m)
}

fn pace(uri: &str, q: &BTreeMap<String, String>) -> Result<Pace, String> {
    match q.get("speed").map(String::as_str) {
        None => Ok(Pace::Speed(1.0)),
        Some("max") => Ok(Pace::AsFastAsPossible),
        Some(v) => match v.parse::<f64>() {
            Ok(s) if s > 0.0 && s.is_finite() => Ok(Pace::Speed(s)),
            _ => Err(format!(
                "{uri}: speed must be a positive number or `max`, got `{v}`"
            )),
        },
    }
}

impl SourceSpec {
    /// Parses a URI; errors name the URI and what is wrong.
    pub fn parse(uri: &str) -> Result<Self, crate::SettingError> {
        let (scheme, rest) = uri.split_once("://").ok_or_else(|| {
            format!(
                "`{uri}` is not a source URI (expected scheme://…, e.g. cdp://239.255.76.67:7667)"
            )
        })?;
        let (target, q) = rest.split_once('?').unwrap_or((rest, ""));
        match scheme {
            "cdp" => {
                let q = query(uri, q, &["iface", "from"])?;
                let addr: SocketAddrV4 = target
                    .parse()
                    .map_err(|_| format!("{uri}: `{target}` is not IPv4-address:port"))?;
                let iface = match q.get("iface") {
                    Some(i) => i
                        .parse()
                        .map_err(|_| format!("{uri}: iface `{i}` is not an IPv4 address"))?,
                    None => Ipv4Addr::UNSPECIFIED,
                };
                let allow_from = match q.get("from") {
                    Some(list) => list
                        .split(',')
                        .map(|ip| {
                            ip.trim()
                                .parse()
                                .map_err(|_| format!("{uri}: from `{ip}` is not an IPv4 address"))
                        })
                        .collect::<Result<Vec<Ipv4Addr>, String>>()?,
                    None => Vec::new(),
                };
                Ok(Self::Cdp(CdpConfig {
                    addr,
                    iface,
                    allow_from,
                }))
            }
            "nlink" | "serial" => {
                if target.is_empty() {
                    return Err(
                        format!("{uri}: no device path (e.g. {scheme}:///dev/ttyUSB0)").into(),
                    );
                }
                let q = query(
                    uri,
                    q,
                    if scheme == "nlink" {
                        &["baud"]
                    } else {
                        &["baud", "self"]
                    },
                )?;
                let baud = match q.get("baud") {
                    Some(b) => b
                        .parse()
                        .map_err(|_| format!("{uri}: baud `{b}` is not a number"))?,
                    None if scheme == "nlink" => 921_600,
                    None => 115_200,
                };
                Ok(if scheme == "nlink" {
                    Self::NLink {
                        path: target.into(),
                        baud,
                    }
                } else {
                    Self::Text {
                        path: target.into(),
                        baud,
                        self_id: q.get("self").cloned().unwrap_or_else(|| "self".into()),
                    }
                })
            }
            "replay" => {
                let q = query(uri, q, &["speed"])?;
                Ok(Self::Replay {
                    path: target.into(),
                    pace: pace(uri, &q)?,
                })
            }
            "sim" => {
                let q = query(
                    uri,
                    q,
                    &[
                        "noise",
                        "seed",
                        "layout",
                        "spacing",
                        "speed",
                        "anchor_ranges",
                    ],
                )?;
                let anchor_ranges = match q.get("anchor_ranges").map(String::as_str) {
                    None | Some("0") => false,
                    Some("1") => true,
                    Some(other) => {
                        return Err(
                            format!("{uri}: anchor_ranges must be 0 or 1, got `{other}`").into(),
                        );
                    }
                };
                let noise = NoiseModel::parse(q.get("noise").map_or("paper", String::as_str))
                    .map_err(|e| format!("{uri}: {e}"))?;
                let seed = q
                    .get("seed")
                    .map_or(Ok(0), |s| s.parse())
                    .map_err(|_| format!("{uri}: seed must be a whole number"))?;
                let spacing = q
                    .get("spacing")
                    .map_or(Ok(3.0), |s| s.parse::<f64>())
                    .map_err(|_| format!("{uri}: spacing must be metres"))?;
                if !(spacing > 0.2 && spacing.is_finite()) {
                    return Err(format!("{uri}: spacing must be more than 0.2 m").into());
                }
                let motion =
                    (target != "demo" && !target.is_empty()).then(|| PathBuf::from(target));
                Ok(Self::Sim {
                    motion,
                    noise,
                    seed,
                    layout: q.get("layout").cloned().unwrap_or_else(|| "feet".into()),
                    spacing,
                    pace: pace(uri, &q)?,
                    anchor_ranges,
                })
            }
            other => Err(format!(
                "{uri}: unknown scheme `{other}`; expected cdp, nlink, serial, replay or sim"
            )
            .into()),
        }
    }

    /// The capture setup a source implies when none is given: the simulator names its nodes itself, and a
    /// recording whose header names its sites and anchors is replayed under those names — as the registered
    /// layout with those sites, or as bare sites ([`SensorLayout::sites_only`], layout `recorded`) when
    /// none has them.
    pub fn implied_setup(&self, layouts: &LayoutRegistry) -> Option<CaptureSetup> {
        match self {
            Self::Sim {
                layout, spacing, ..
            } => Some(CaptureSetup::by_name(
                layouts.get(layout).ok()?.clone(),
                Anchors::square(*spacing),
            )),
            Self::Replay { path, .. } if path.extension().is_none_or(|e| e != "cdplog") => {
                let file = std::fs::File::open(path).ok()?;
                let origin = path.display().to_string();
                let rec =
                    crate::recording::read_recording_header(std::io::BufReader::new(file), &origin)
                        .ok()?;
                // A body no registered layout describes (an animal) replays as its bare sites.
                let layout = match rec.layout(layouts, &origin) {
                    Ok((layout, _)) => layout,
                    Err(_) => SensorLayout::sites_only("recorded", &rec.nodes[..rec.sites]).ok()?,
                };
                Some(CaptureSetup::by_name(layout, rec.anchors?))
            }
            _ => None,
        }
    }
}

/// Opens a source; errors (bad URI, port in use, unreadable file, missing feature) say what and where.
pub fn open_source(uri: &str, capacity: usize) -> Result<SourceHandle, String> {
    let spec = SourceSpec::parse(uri)?;
    match spec {
        SourceSpec::Cdp(cfg) => {
            let sock = cdp::bind(&cfg)
                .map_err(|e| format!("{uri}: cannot listen on {}: {e}", cfg.addr))?;
            Ok(cdp::spawn(uri, sock, cfg.allow_from, capacity))
        }
        #[cfg(feature = "serial")]
        SourceSpec::NLink { path, baud } => Ok(super::serial::spawn(
            uri,
            super::serial::SerialConfig {
                path,
                baud,
                protocol: super::serial::SerialProtocol::NLink,
            },
            capacity,
        )),
        #[cfg(feature = "serial")]
        SourceSpec::Text {
            path,
            baud,
            self_id,
        } => Ok(super::serial::spawn(
            uri,
            super::serial::SerialConfig {
                path,
                baud,
                protocol: super::serial::SerialProtocol::Text { self_id },
            },
            capacity,
        )),
        #[cfg(not(feature = "serial"))]
        SourceSpec::NLink { .. } | SourceSpec::Text { .. } => Err(format!(
            "{uri}: this build has no serial support; rebuild with the `serial` feature"
        )),
        SourceSpec::Replay { path, pace } => {
            if path.extension().is_some_and(|e| e == "cdplog") {
                replay::spawn_cdplog(&path, pace, capacity)
            } else {
                replay::spawn_recording(&path, pace, capacity)
            }
        }
        SourceSpec::Sim {
            motion,
            noise,
            seed,
            layout,
            spacing,
            pace,
            anchor_ranges,
        } => {
            let layouts = LayoutRegistry::default();
            let layout = layouts
                .get(&layout)
                .map_err(|e| format!("{uri}: {e}"))?
                .clone();
            let opts = ClipOptions::default();
            let clip = match &motion {
                Some(p) => load_clip(p, &opts).map_err(|e| format!("{uri}: {e}"))?,
                None => clip_from_bvh(&demo_bvh(600.0), "demo-walk", "<demo>", &opts)
                    .map_err(|e| e.to_string())?,
            };
            let cfg = SimConfig {
                layout,
                anchors: Anchors::square(spacing),
                noise,
                seed,
            };
            Ok(sim_source::spawn(
                uri,
                clip,
                cfg,
                sim_source::SimExtras { anchor_ranges },
                pace,
                capacity,
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_with_sites_and_anchors_implies_its_setup() {
        let dir = tempfile::tempdir().unwrap();
        let layouts = LayoutRegistry::default();
        // Sites in another order than the layout's: the set decides.
        let take = dir.path().join("take.csv");
        std::fs::write(
            &take,
            "# wip_mocap recording v1\n# sites: head,pelvis,l_wrist,r_wrist,l_foot,r_foot\n\
             # anchors: anchor_o=0,0,0;anchor_x=4,0,0;anchor_z=0,0,4\n\
             t,node_a,node_b,distance_m,quality\n0.0,pelvis,anchor_o,1.5,1.0\n",
        )
        .unwrap();
        let spec = SourceSpec::parse(&format!("replay://{}", take.display())).unwrap();
        let setup = spec.implied_setup(&layouts).expect("implied by the header");
        assert_eq!(setup.subjects[0].layout.name, "feet");
        assert_eq!(
            setup.anchors.reference()[1],
            glam::DVec3::new(4.0, 0.0, 0.0)
        );
        assert_eq!(setup.anchor_ids, vec!["anchor_o", "anchor_x", "anchor_z"]);
        // Sites no layout has (an animal's) replay as bare sites, in the recorded order.
        let dog = dir.path().join("dog.csv");
        std::fs::write(
            &dog,
            "# wip_mocap recording v1\n# sites: Spine2,Head,LeftPaw,RightPaw,LeftFoot,RightFoot\n\
             # anchors: anchor_o=0,0,0;anchor_x=4,0,0;anchor_z=0,0,4\n\
             t,node_a,node_b,distance_m,quality\n0.0,Spine2,anchor_o,1.5,1.0\n",
        )
        .unwrap();
        let spec = SourceSpec::parse(&format!("replay://{}", dog.display())).unwrap();
        let setup = spec.implied_setup(&layouts).expect("implied by the header");
        let layout = &setup.subjects[0].layout;
        assert_eq!(layout.name, "recorded");
        assert_eq!(layout.site_names()[0], "Spine2");
        assert_eq!(layout.site_joints(), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(layout.joints.parents[3], Some(0));
        // A raw recording implies nothing.
        let raw = dir.path().join("raw.csv");
        std::fs::write(
            &raw,
            "# wip_mocap recording v1\nt,node_a,node_b,distance_m,quality\n0.0,A,B,1.0,1.0\n",
        )
        .unwrap();
        let spec = SourceSpec::parse(&format!("replay://{}", raw.display())).unwrap();
        assert_eq!(spec.implied_setup(&layouts), None);
    }

    #[test]
    fn uris_parse_with_defaults_and_bad_ones_say_why() {
        assert_eq!(
            SourceSpec::parse("cdp://239.255.76.67:7667?iface=10.0.0.2").unwrap(),
            SourceSpec::Cdp(CdpConfig {
                addr: "239.255.76.67:7667".parse().unwrap(),
                iface: "10.0.0.2".parse().unwrap(),
                allow_from: Vec::new(),
            })
        );
        assert_eq!(
            SourceSpec::parse("cdp://0.0.0.0:7667?from=10.0.0.7,10.0.0.8").unwrap(),
            SourceSpec::Cdp(CdpConfig {
                addr: "0.0.0.0:7667".parse().unwrap(),
                iface: Ipv4Addr::UNSPECIFIED,
                allow_from: vec!["10.0.0.7".parse().unwrap(), "10.0.0.8".parse().unwrap()],
            })
        );
        assert!(
            SourceSpec::parse("cdp://0.0.0.0:7667?from=10.0.0.7,nowhere")
                .unwrap_err()
                .to_string()
                .contains("from `nowhere` is not an IPv4 address")
        );
        assert_eq!(
            SourceSpec::parse("nlink:///dev/ttyUSB0").unwrap(),
            SourceSpec::NLink {
                path: "/dev/ttyUSB0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            SourceSpec::parse("serial:///dev/ttyACM0?baud=57600&self=A7").unwrap(),
            SourceSpec::Text {
                path: "/dev/ttyACM0".into(),
                baud: 57_600,
                self_id: "A7".into()
            }
        );
        assert_eq!(
            SourceSpec::parse("replay://x.csv?speed=max").unwrap(),
            SourceSpec::Replay {
                path: "x.csv".into(),
                pace: Pace::AsFastAsPossible
            }
        );
        assert!(matches!(
            SourceSpec::parse("sim://demo?noise=clean&seed=3").unwrap(),
            SourceSpec::Sim {
                motion: None,
                seed: 3,
                anchor_ranges: false,
                ..
            }
        ));
        assert!(matches!(
            SourceSpec::parse("sim://demo?anchor_ranges=1").unwrap(),
            SourceSpec::Sim {
                anchor_ranges: true,
                ..
            }
        ));
        for (bad, why) in [
            ("ftp://x", "unknown scheme `ftp`"),
            ("cdp://nowhere", "not IPv4-address:port"),
            ("cdp://1.2.3.4:5?ifce=1", "unknown option `ifce`"),
            ("nlink://", "no device path"),
            ("replay://x.csv?speed=-1", "positive number"),
            ("sim://demo?noise=loud", "unknown noise model"),
            (
                "sim://demo?anchor_ranges=yes",
                "anchor_ranges must be 0 or 1",
            ),
            ("/dev/ttyUSB0", "not a source URI"),
        ] {
            let e = SourceSpec::parse(bad).unwrap_err();
            assert!(e.to_string().contains(why), "{bad}: {e}");
        }
    }
}
