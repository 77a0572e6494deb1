//! `imsl devsim kinect DIR`: renders a world as a Kinect v1 would see it into a fakenect dump,
//! which Debian's fakenect library replays in place of a device (`--camera freenect` without
//! a Kinect).
//!
//! The world's camera is replaced by the Kinect's 640x480 colour camera with its nominal
//! intrinsics (the ones the freenect driver reports), keeping its mounting, range and noise;
//! the edge margin scales with the width. Frame `i` is rendered at the world's action
//! `i mod actions` and the dump is written by [`imsl_hw::camera::kinect::write_fakenect_dump`].

use anyhow::{Context, Result, bail};
use imsl_common::driver::CameraDriver;
use imsl_hw::camera::kinect;
use imsl_sim::drivers::SimCamera;
use imsl_sim::world::World;
use std::path::Path;

/// Frames per second of the dump's timestamps (the Kinect's rate).
const FPS: f64 = 30.0;

/// `world` (`room`, `turntable` or a world file) with the camera of a Kinect v1.
pub fn kinect_world(world: &str) -> Result<World> {
    let (text, origin) = match imsl_sim::world::built_in(world) {
        Some(text) => (text.to_string(), format!("built-in {world}")),
        None => (
            std::fs::read_to_string(world).with_context(|| {
                format!(
                    "reading world {world} (expected {} or a world file)",
                    imsl_sim::world::BUILT_IN_NAMES
                )
            })?,
            world.to_string(),
        ),
    };
    // Validate the world as it is first, so its own errors name its own lines.
    World::from_toml_named(&text, &origin)?;
    let mut table: toml::Table = text
        .parse()
        .with_context(|| format!("parsing world {origin}"))?;
    let Some(toml::Value::Table(camera)) = table.get_mut("camera") else {
        bail!("world {origin}: no [camera] table");
    };
    let width = camera
        .get("width")
        .and_then(toml::Value::as_integer)
        .filter(|w| *w > 0)
        .with_context(|| format!("world {origin}: camera.width is not a positive integer"))?;
    let format = kinect::format();
    let border = camera
        .get("border_px")
        .and_then(toml::Value::as_integer)
        .unwrap_or(0);
    let scaled_border = (border * i64::from(format.width) + width / 2) / width;
    for (key, value) in [
        ("width", toml::Value::Integer(i64::from(format.width))),
        ("height", toml::Value::Integer(i64::from(format.height))),
        ("fx", toml::Value::Float(format.fx)),
        ("fy", toml::Value::Float(format.fy)),
        ("cx", toml::Value::Float(format.cx)),
        ("cy", toml::Value::Float(format.cy)),
        ("border_px", toml::Value::Integer(scaled_border)),
    ] {
        camera.insert(key.to_string(), value);
    }
    let text = toml::to_string(&table).context("writing the Kinect world")?;
    Ok(World::from_toml_named(
        &text,
        &format!("{origin} seen by a Kinect"),
    )?)
}

/// Renders `frames` frames of `world` seen by a Kinect into a fakenect dump in `dir`, frame
/// `i` at the world's action `i mod actions`, 1/30 s apart. Returns the poses rendered.
pub fn write_dump(dir: &Path, world: &World, frames: usize, seed: u64) -> Result<Vec<f64>> {
    if frames == 0 {
        bail!("--frames 0: a dump needs at least one frame");
    }
    let mut camera = SimCamera::new(world, seed);
    let mut header = camera.format();
    let layout = header.layout();
    if (header.width, header.height) != (kinect::WIDTH, kinect::HEIGHT) {
        bail!(
            "world {}: renders {}x{}, a Kinect dump needs {}x{}",
            world.name(),
            header.width,
            header.height,
            kinect::WIDTH,
            kinect::HEIGHT
        );
    }
    let actions = world.actions();
    let mut payload = vec![0u8; layout.len()];
    let mut dump = Vec::with_capacity(frames);
    let mut poses = Vec::with_capacity(frames);
    for i in 0..frames {
        let theta = actions[i % actions.len()];
        camera
            .capture(i as u64, theta, &mut header, &mut payload)
            .map_err(|e| anyhow::anyhow!("rendering frame {i}: {e}"))?;
        let (rgb, depth) = layout.split(&payload);
        let mm = depth
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        dump.push((rgb.to_vec(), mm));
        poses.push(theta);
    }
    kinect::write_fakenect_dump(dir, &dump, 1.0 / FPS)
        .with_context(|| format!("writing the fakenect dump in {}", dir.display()))?;
    Ok(poses)
}

/// `imsl devsim kinect DIR [--world W] [--frames N] [--seed S]`.
pub fn command(dir: &Path, world: &str, frames: usize, seed: u64) -> Result<()> {
    let world = kinect_world(world)?;
    let poses = write_dump(dir, &world, frames, seed)?;
    println!(
        "fakenect dump of {} frames of {} in {} (poses {:.3} to {:.3})",
        poses.len(),
        world.name(),
        dir.display(),
        poses.iter().copied().fold(f64::INFINITY, f64::min),
        poses.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    println!(
        "try it: IMSL_FREENECT_LIBRARY={FAKENECT_LIBRARY} FAKENECT_PATH={} imsl run --camera freenect",
        dir.display()
    );
    Ok(())
}

/// Where Debian's package libfreenect0.5 installs fakenect.
pub const FAKENECT_LIBRARY: &str = "/usr/lib/x86_64-linux-gnu/fakenect/libfreenect.so.0.5";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worlds_get_the_kinect_camera() {
        for name in ["room", "turntable"] {
            let world = kinect_world(name).unwrap();
            let camera = world.camera();
            assert_eq!((camera.width, camera.height), (640, 480), "{name}");
            assert_eq!((camera.fx, camera.cx), (525.0, 319.5), "{name}");
            assert_eq!(
                world.actions(),
                World::from_arg(name).unwrap().actions(),
                "{name}"
            );
        }
        // The room renders at 320x240 with a 24 px margin: 48 px at 640.
        assert_eq!(kinect_world("room").unwrap().border_px(), 48);
        let e = kinect_world("/nonexistent/world.toml").unwrap_err();
        assert!(
            format!("{e:#}").contains("/nonexistent/world.toml"),
            "{e:#}"
        );
    }

    #[test]
    fn a_dump_has_every_frame_at_the_world_actions() {
        let dir = std::env::temp_dir().join(format!("imsl-kdump-{}", std::process::id()));
        let world = kinect_world("room").unwrap();
        let poses = write_dump(&dir, &world, 3, 0).unwrap();
        assert_eq!(poses, world.actions()[..3].to_vec());
        let index = std::fs::read_to_string(dir.join("INDEX.txt")).unwrap();
        assert_eq!(index.lines().count(), 6);
        assert!(index.lines().nth(2).unwrap().starts_with("d-0.033333-1-"));
        assert!(write_dump(&dir, &world, 0, 0).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
