//! The screenshot test: the `puppet` example renders a window for a fixed number of frames and saves the
//! last one; the PNG must show the character (pixels of its shirt's blue) and the egui panel (its dark
//! window fill in the top-left corner, where the devices window opens).
//!
//! Needs the `egui` feature (which builds the examples this test runs: `cargo test --features egui`), an X
//! display — `$DISPLAY`, or `Xvfb` on the `PATH`, started here — and a Vulkan driver; CI installs Debian's
//! `xvfb` and `mesa-vulkan-drivers` (lavapipe, software rendering). Without a display or driver the test
//! says so and skips.
#![cfg(feature = "egui")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[path = "../plugin/test_support.rs"]
mod test_support;
use test_support::{Need, current_test, skip};

/// The example binaries sit next to the package's binaries, in `examples/`.
fn example(name: &str) -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_wip-mocap"));
    bin.parent().unwrap().join("examples").join(name)
}

struct Xvfb(Child);

impl Drop for Xvfb {
    /// Asks the server to stop (SIGTERM), so it removes its lock file and socket; kills it only if it
    /// has not gone within 2 s. A killed server leaves both behind.
    fn drop(&mut self) {
        if let Ok(pid) = libc::pid_t::try_from(self.0.id()) {
            // SAFETY: `kill` only sends a signal to our own child, which has not been reaped yet.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(2) {
                if matches!(self.0.try_wait(), Ok(Some(_))) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Whether X display `:n` is taken: its lock file names a process that is still alive. A lock (and
/// socket) left by a server that was killed names a dead process; both are removed so `:n` can be used.
fn display_taken(n: u32) -> bool {
    let lock = format!("/tmp/.X{n}-lock");
    let socket = format!("/tmp/.X11-unix/X{n}");
    let Ok(text) = std::fs::read_to_string(&lock) else {
        // No lock: a socket alone is left over (or belongs to a server that keeps no lock: leave it).
        return Path::new(&socket).exists();
    };
    let alive = text
        .trim()
        .parse::<u32>()
        .is_ok_and(|pid| Path::new(&format!("/proc/{pid}")).exists());
    if !alive {
        let _ = std::fs::remove_file(&socket);
        let _ = std::fs::remove_file(&lock);
    }
    alive
}

/// A display to render on: `$DISPLAY`, or a private Xvfb. `Err` says why there is none.
fn display() -> Result<(String, Option<Xvfb>), String> {
    if let Ok(d) = std::env::var("DISPLAY")
        && !d.is_empty()
    {
        return Ok((d, None));
    }
    for n in 90..110 {
        if display_taken(n) {
            continue;
        }
        let child = Command::new("Xvfb")
            .args([
                format!(":{n}").as_str(),
                "-screen",
                "0",
                "1280x720x24",
                "-nolisten",
                "tcp",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("no $DISPLAY and Xvfb could not start ({e}); install xvfb"))?;
        let x = Xvfb(child);
        let t0 = Instant::now();
        while !Path::new(&format!("/tmp/.X11-unix/X{n}")).exists() {
            if t0.elapsed() > Duration::from_secs(10) {
                return Err("Xvfb did not open its socket within 10 s".into());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        return Ok((format!(":{n}"), Some(x)));
    }
    Err("no free X display number in :90–:109".into())
}

fn vulkan_driver() -> bool {
    ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"]
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .flatten()
        .any(|e| e.path().extension().is_some_and(|x| x == "json"))
}

fn read_png(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let file = std::fs::File::open(path).unwrap();
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let px = buf[..info.buffer_size()]
        .chunks(ch)
        .map(|c| {
            if ch >= 3 {
                [c[0], c[1], c[2]]
            } else {
                [c[0], c[0], c[0]]
            }
        })
        .collect();
    (info.width, info.height, px)
}

#[test]
fn the_puppet_example_renders_the_character_and_the_panel() {
    if !vulkan_driver() {
        skip(
            Need::Screenshot,
            &current_test(),
            "no Vulkan driver (install mesa-vulkan-drivers for lavapipe)",
        );
        return;
    }
    let (display, _xvfb) = match display() {
        Ok(d) => d,
        Err(why) => {
            skip(Need::Screenshot, &current_test(), &why);
            return;
        }
    };
    let exe = example("puppet");
    assert!(
        exe.exists(),
        "{} is missing: run this test through `cargo test --features egui`, which builds the examples",
        exe.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("puppet.png");
    let out = Command::new(&exe)
        .args(["--frames", "90", "--screenshot"])
        .arg(&shot)
        .env("DISPLAY", &display)
        .env_remove("WAYLAND_DISPLAY")
        .current_dir(dir.path())
        .output()
        .unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "puppet failed: {log}");
    assert!(shot.exists(), "no screenshot written: {log}");
    let (w, h, px) = read_png(&shot);
    assert_eq!((w, h), (1280, 720), "window size");
    // The character: the shirt's blue (sRGB 0.12, 0.35, 0.75 before lighting).
    let blue = px
        .iter()
        .filter(|p| {
            let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
            b > r + 60 && b > g + 30
        })
        .count();
    assert!(
        blue > 300,
        "only {blue} shirt-blue pixels: the character is not on screen"
    );
    // The egui devices window at the top left: egui's dark window fill.
    let (mut panel, mut n) = (0, 0);
    for y in 16..120 {
        for x in 16..200 {
            let p = px[(y * w + x) as usize];
            n += 1;
            if p.iter().all(|c| (20..=40).contains(c)) {
                panel += 1;
            }
        }
    }
    assert!(
        panel * 3 > n,
        "the top-left corner has {panel} of {n} egui-fill pixels: the panel did not render"
    );
    println!(
        "{}",
        log.lines().find(|l| l.starts_with("puppet:")).unwrap_or("")
    );
}
