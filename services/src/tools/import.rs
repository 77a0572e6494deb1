//! `imsl import tum DIR --out FILE.mcap`: converts a TUM RGB-D dataset folder into a
//! camera-only recording that `--camera replay:FILE.mcap` plays back.
//!
//! The TUM layout: `rgb.txt` and `depth.txt` list `timestamp filename` lines (`#` starts a
//! comment), the files are 640x480 8-bit colour PNGs and 16-bit depth PNGs with 5000 units per
//! metre (0 = no reading). Colour and depth are paired like TUM's `associate.py`: candidate
//! pairs within the largest difference, closest first, each image used once. Depth is
//! converted to millimetres (rounded), the recording's depth unit.

use anyhow::Result;
use imsl_common::msg::{FrameHeader, FrameLayout, NO_ACTION, Stamp};
use imsl_hw::mcap_io::{RecordingError, RecordingWriter};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// TUM depth units per metre.
pub const TUM_DEPTH_FACTOR: u32 = 5000;

/// Why a dataset could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {reason}", path.display())]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{}: {reason}", path.display())]
    Image { path: PathBuf, reason: String },
    #[error("{}: no colour image has a depth image within {max_difference} s", dir.display())]
    NoPairs { dir: PathBuf, max_difference: f64 },
    #[error("--intrinsics '{value}': {reason}")]
    Intrinsics { value: String, reason: String },
    #[error("--max-difference {0}: expected a positive number of seconds")]
    MaxDifference(f64),
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The TUM ROS default (used for the `freiburg*` sequences' pre-registered depth).
    pub const DEFAULT: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };
    pub const FR1: Intrinsics = Intrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
    };
    pub const FR2: Intrinsics = Intrinsics {
        fx: 520.9,
        fy: 521.0,
        cx: 325.1,
        cy: 249.7,
    };
    pub const FR3: Intrinsics = Intrinsics {
        fx: 535.4,
        fy: 539.2,
        cx: 320.1,
        cy: 247.6,
    };

    /// Reads `auto`, `default`, `fr1`, `fr2`, `fr3` or `FX,FY,CX,CY`; `auto` picks the
    /// Freiburg camera named in `dir` (`freiburg1`, ...) or the default.
    pub fn parse(value: &str, dir: &Path) -> Result<Intrinsics, ImportError> {
        let named = |name: &str| match name {
            "default" => Some(Intrinsics::DEFAULT),
            "fr1" | "freiburg1" => Some(Intrinsics::FR1),
            "fr2" | "freiburg2" => Some(Intrinsics::FR2),
            "fr3" | "freiburg3" => Some(Intrinsics::FR3),
            _ => None,
        };
        if value == "auto" {
            let name = dir
                .canonicalize()
                .unwrap_or_else(|_| dir.to_path_buf())
                .to_string_lossy()
                .to_lowercase();
            let found = ["freiburg1", "freiburg2", "freiburg3"]
                .into_iter()
                .find(|f| name.contains(f));
            return Ok(found.and_then(named).unwrap_or(Intrinsics::DEFAULT));
        }
        if let Some(i) = named(value) {
            return Ok(i);
        }
        let err = |reason: &str| ImportError::Intrinsics {
            value: value.to_string(),
            reason: reason.to_string(),
        };
        let nums: Vec<f64> = value
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| err("expected auto, default, fr1, fr2, fr3 or FX,FY,CX,CY"))?;
        match nums[..] {
            [fx, fy, cx, cy]
                if [fx, fy].iter().all(|v| v.is_finite() && *v > 0.0)
                    && [cx, cy].iter().all(|v| v.is_finite()) =>
            {
                Ok(Intrinsics { fx, fy, cx, cy })
            }
            [_, _, _, _] => Err(err("focal lengths must be positive, centres finite")),
            _ => Err(err("expected auto, default, fr1, fr2, fr3 or FX,FY,CX,CY")),
        }
    }
}

/// One line of `rgb.txt` or `depth.txt`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TumEntry {
    /// Timestamp in nanoseconds (the file's seconds, exactly).
    pub t_ns: u64,
    /// The image file, relative to the dataset folder.
    pub file: PathBuf,
}

/// Seconds with an optional fraction (`1305031102.175304`) as exact nanoseconds.
fn parse_timestamp(s: &str) -> Option<u64> {
    let (whole, frac) = s.split_once('.').unwrap_or((s, ""));
    if whole.is_empty()
        || frac.len() > 9
        || !(whole.bytes().chain(frac.bytes())).all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let secs: u64 = whole.parse().ok()?;
    let mut ns: u64 = if frac.is_empty() {
        0
    } else {
        frac.parse().ok()?
    };
    for _ in frac.len()..9 {
        ns *= 10;
    }
    secs.checked_mul(1_000_000_000)?.checked_add(ns)
}

/// Parses a TUM list (`timestamp filename` per line, `#` comments, blank lines ignored).
pub fn parse_list(path: &Path, text: &str) -> Result<Vec<TumEntry>, ImportError> {
    let mut entries = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let bad = |reason: String| ImportError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            reason,
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        let [stamp, file] = fields[..] else {
            return Err(bad(format!(
                "expected 'timestamp filename', found '{line}'"
            )));
        };
        let t_ns = parse_timestamp(stamp).ok_or_else(|| {
            bad(format!(
                "timestamp '{stamp}' is not a number of seconds (like 1305031102.175304)"
            ))
        })?;
        entries.push(TumEntry {
            t_ns,
            file: PathBuf::from(file),
        });
    }
    Ok(entries)
}

/// Pairs colour and depth entries within `max_ns` like TUM's `associate.py` (closest pairs
/// first, each entry used once); returns (colour, depth) indexes in colour time order.
pub fn associate(rgb: &[TumEntry], depth: &[TumEntry], max_ns: u64) -> Vec<(usize, usize)> {
    let mut by_time: Vec<usize> = (0..depth.len()).collect();
    by_time.sort_by_key(|&j| depth[j].t_ns);
    let mut candidates = Vec::new();
    for (i, r) in rgb.iter().enumerate() {
        let lo = r.t_ns.saturating_sub(max_ns);
        let start = by_time.partition_point(|&j| depth[j].t_ns < lo);
        for &j in by_time[start..]
            .iter()
            .take_while(|&&j| depth[j].t_ns <= r.t_ns.saturating_add(max_ns))
        {
            candidates.push((r.t_ns.abs_diff(depth[j].t_ns), i, j));
        }
    }
    candidates.sort_unstable();
    let (mut rgb_used, mut depth_used) = (vec![false; rgb.len()], vec![false; depth.len()]);
    let mut pairs = Vec::new();
    for (_, i, j) in candidates {
        if !rgb_used[i] && !depth_used[j] {
            rgb_used[i] = true;
            depth_used[j] = true;
            pairs.push((i, j));
        }
    }
    pairs.sort_by_key(|&(i, _)| (rgb[i].t_ns, i));
    pairs
}

/// What an import wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportSummary {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    /// Colour images without a depth image within the largest difference.
    pub unpaired: usize,
    pub intrinsics: Intrinsics,
}

/// Options of a TUM import.
#[derive(Clone, Debug)]
pub struct TumOptions {
    pub intrinsics: Intrinsics,
    pub max_difference_s: f64,
    pub max_frames: Option<usize>,
}

fn read_text(path: &Path) -> Result<String, ImportError> {
    std::fs::read_to_string(path).map_err(|e| ImportError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

fn load_rgb(path: &Path) -> Result<image::RgbImage, ImportError> {
    let img = image::open(path).map_err(|e| ImportError::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    Ok(img.to_rgb8())
}

/// Loads a TUM depth PNG as millimetres.
fn load_depth_mm(path: &Path) -> Result<(u32, u32, Vec<u16>), ImportError> {
    let img = image::open(path).map_err(|e| ImportError::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let image::DynamicImage::ImageLuma16(depth) = img else {
        return Err(ImportError::Image {
            path: path.to_path_buf(),
            reason: format!(
                "a {:?} image, expected a 16-bit grayscale depth PNG",
                img.color()
            ),
        });
    };
    let half = TUM_DEPTH_FACTOR / 2000;
    let mm = depth
        .as_raw()
        .iter()
        .map(|&v| ((v as u32 + half) * 1000 / TUM_DEPTH_FACTOR) as u16)
        .collect();
    Ok((depth.width(), depth.height(), mm))
}

/// Imports the TUM dataset in `dir` into the recording `out`.
pub fn import_tum(
    dir: &Path,
    out: &Path,
    options: &TumOptions,
) -> Result<ImportSummary, ImportError> {
    if !(options.max_difference_s.is_finite() && options.max_difference_s > 0.0) {
        return Err(ImportError::MaxDifference(options.max_difference_s));
    }
    let rgb_list = dir.join("rgb.txt");
    let depth_list = dir.join("depth.txt");
    let rgb = parse_list(&rgb_list, &read_text(&rgb_list)?)?;
    let depth = parse_list(&depth_list, &read_text(&depth_list)?)?;
    let max_ns = (options.max_difference_s * 1e9).round() as u64;
    let mut pairs = associate(&rgb, &depth, max_ns);
    if pairs.is_empty() {
        return Err(ImportError::NoPairs {
            dir: dir.to_path_buf(),
            max_difference: options.max_difference_s,
        });
    }
    let unpaired = rgb.len() - pairs.len();
    if let Some(n) = options.max_frames {
        pairs.truncate(n);
    }
    let i = options.intrinsics;
    let mut md = BTreeMap::new();
    md.insert("source".to_string(), "tum-rgbd".to_string());
    md.insert("dataset".to_string(), dir.display().to_string());
    md.insert(
        "intrinsics".to_string(),
        format!("{},{},{},{}", i.fx, i.fy, i.cx, i.cy),
    );
    md.insert(
        "depth".to_string(),
        format!("converted from 1/{TUM_DEPTH_FACTOR} m to mm"),
    );
    let mut writer = RecordingWriter::create(out, &md)?;
    let mut size: Option<(u32, u32, PathBuf)> = None;
    let mut payload = Vec::new();
    for (k, &(ri, di)) in pairs.iter().enumerate() {
        let rgb_path = dir.join(&rgb[ri].file);
        let depth_path = dir.join(&depth[di].file);
        let colour = load_rgb(&rgb_path)?;
        let (dw, dh, mm) = load_depth_mm(&depth_path)?;
        let (w, h) = colour.dimensions();
        if (dw, dh) != (w, h) {
            return Err(ImportError::Image {
                path: depth_path,
                reason: format!(
                    "{dw}x{dh}, its colour image {} is {w}x{h}",
                    rgb_path.display()
                ),
            });
        }
        match &size {
            None => size = Some((w, h, rgb_path.clone())),
            Some((w0, h0, first)) if (*w0, *h0) != (w, h) => {
                return Err(ImportError::Image {
                    path: rgb_path,
                    reason: format!("{w}x{h}, the first image {} is {w0}x{h0}", first.display()),
                });
            }
            Some(_) => {}
        }
        let layout = FrameLayout {
            width: w,
            height: h,
        };
        payload.clear();
        payload.extend_from_slice(colour.as_raw());
        payload.extend(mm.iter().flat_map(|v| v.to_le_bytes()));
        debug_assert_eq!(payload.len(), layout.len());
        let t = rgb[ri].t_ns;
        let header = FrameHeader {
            stamp: Stamp {
                t_ns: t,
                ..Stamp::new(k as u64)
            },
            width: w,
            height: h,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            depth_scale: 0.001,
            theta: f64::NAN,
            action: NO_ACTION,
            _reserved: 0,
        };
        writer.write_frame(&header, &payload, t)?;
    }
    writer.finish()?;
    let (width, height, _) = size.unwrap_or((0, 0, PathBuf::new()));
    Ok(ImportSummary {
        frames: pairs.len(),
        width,
        height,
        unpaired,
        intrinsics: i,
    })
}

#[cfg(test)]
mod tests;
