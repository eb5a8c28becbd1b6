//! `dualcam cameras`: the V4L2 devices of this machine, each with its driver, the formats and
//! frame sizes it offers (and whether the camera service can take 640×480 from it), and its
//! controls with their ranges and current values (exposure, gain and white balance among
//! them: what `dualcam-camera --exposure/--gain/--white-balance` hold).

use clap::Args;
use dualcam_camera::v4l2::{choose_format, list};

/// Arguments of `dualcam cameras`.
#[derive(Debug, Args)]
pub struct CamerasArgs {
    /// The frame size the rig wants.
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    pub size: (u32, u32),
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("size {s:?}: write WIDTHxHEIGHT"))?;
    match (w.parse::<u32>(), h.parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("size {s:?}: write WIDTHxHEIGHT, both positive")),
    }
}

/// Runs `dualcam cameras`.
pub fn run(a: CamerasArgs) -> anyhow::Result<()> {
    let devices = list();
    if devices.is_empty() {
        println!(
            "no V4L2 device (/dev/video*) here: plug a camera in (and check `dmesg` for its driver), or load v4l2loopback for a virtual one"
        );
        return Ok(());
    }
    let (w, h) = a.size;
    for d in devices {
        println!("{}: {} ({}, {})", d.path.display(), d.card, d.driver, d.bus);
        if !d.captures {
            println!("  no video capture (a metadata node): not a camera source");
            continue;
        }
        for f in &d.formats {
            println!(
                "  format {} ({}): {}",
                String::from_utf8_lossy(&f.fourcc),
                f.description,
                f.sizes_text()
            );
        }
        match choose_format(&d.formats, w, h) {
            Ok(wire) => println!(
                "  the camera service takes {} at {w}x{h}: --source v4l2:{}",
                String::from_utf8_lossy(&wire.fourcc()),
                d.path.display()
            ),
            Err(e) => println!("  NOT usable at {w}x{h}: it {e}"),
        }
        for (c, value) in &d.controls {
            println!(
                "  control {:<32} {:>6} ({}..={}, default {}){}",
                c.name,
                value.map_or("-".into(), |v| v.to_string()),
                c.minimum,
                c.maximum,
                c.default,
                if c.fixed {
                    " read-only or inactive"
                } else {
                    ""
                }
            );
        }
    }
    Ok(())
}
