//! Tests of the TUM importer on a tiny synthetic dataset written here.

use super::*;
use imsl_common::driver::CameraDriver;
use imsl_hw::mcap_io::{Recorded, RecordingReader, Select, read_info, topics};
use imsl_hw::replay::{Pace, ReplayCamera, ReplaySource};

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!(
            "imsl-import-{}-{tag}-rgbd_dataset_freiburg1_test",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("rgb")).unwrap();
        std::fs::create_dir_all(dir.join("depth")).unwrap();
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const W: u32 = 8;
const H: u32 = 6;

fn colour(i: u32) -> image::RgbImage {
    image::RgbImage::from_fn(W, H, |x, y| {
        image::Rgb([(x * 30) as u8, (y * 40) as u8, (i * 50) as u8])
    })
}

fn depth(i: u32) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
    // 5000 units per metre; 0 is no reading.
    image::ImageBuffer::from_fn(W, H, |x, y| {
        image::Luma([if x == 0 {
            0
        } else {
            (5000 + 1000 * i + x * 7 + y) as u16
        }])
    })
}

/// Three colour and three depth images; the third depth is 30 ms off its colour image.
fn dataset(tag: &str) -> TempDir {
    let d = TempDir::new(tag);
    let rgb_t = [
        "1305031102.175304",
        "1305031102.211214",
        "1305031102.243211",
    ];
    let depth_t = [
        "1305031102.160407",
        "1305031102.226738",
        "1305031102.273211",
    ];
    let mut rgb_txt = String::from(
        "# color images\n# file: 'rgbd_dataset_freiburg1_test.bag'\n# timestamp filename\n",
    );
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n\n");
    for i in 0..3u32 {
        let r = format!("rgb/{}.png", rgb_t[i as usize]);
        let dp = format!("depth/{}.png", depth_t[i as usize]);
        colour(i).save(d.0.join(&r)).unwrap();
        depth(i).save(d.0.join(&dp)).unwrap();
        rgb_txt.push_str(&format!("{} {r}\n", rgb_t[i as usize]));
        depth_txt.push_str(&format!("{} {dp}\n", depth_t[i as usize]));
    }
    std::fs::write(d.0.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(d.0.join("depth.txt"), depth_txt).unwrap();
    d
}

fn options() -> TumOptions {
    TumOptions {
        intrinsics: Intrinsics::DEFAULT,
        max_difference_s: 0.02,
        max_frames: None,
    }
}

#[test]
fn imports_associated_pairs_in_millimetres_and_replays_them() {
    let d = dataset("ok");
    let out = d.0.join("tum.mcap");
    let mut opts = options();
    opts.intrinsics = Intrinsics::parse("auto", &d.0).unwrap();
    assert_eq!(opts.intrinsics, Intrinsics::FR1);
    let s = import_tum(&d.0, &out, &opts).unwrap();
    assert_eq!((s.frames, s.unpaired, s.width, s.height), (2, 1, W, H));
    let info = read_info(&out).unwrap();
    assert_eq!(info.count(topics::FRAME), 2);
    assert_eq!(info.count(topics::CAMERA_INFO), 2);
    assert_eq!(info.count(topics::COMMAND), 0);
    assert_eq!(info.metadata["source"], "tum-rgbd");
    let frames: Vec<_> = RecordingReader::open(&out, Select::All)
        .unwrap()
        .map(|r| match r.unwrap() {
            Recorded::Frame(f) => f,
            other => panic!("camera-only recording holds {other:?}"),
        })
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let i = k as u32;
        assert_eq!(f.header.stamp.k, k as u64);
        assert_eq!(
            (f.header.fx, f.header.cy, f.header.depth_scale),
            (517.3, 255.3, 0.001)
        );
        assert_eq!(
            &f.payload[..(W * H * 3) as usize],
            colour(i).as_raw().as_slice()
        );
        let fr = imsl_common::msg::FrameRef::new(&f.header, &f.payload);
        assert_eq!(fr.depth_raw(0, 2), 0);
        // 5000 + 1000 i + 3*7 + 2 units of 1/5000 m, in millimetres (rounded).
        let units = 5000 + 1000 * i + 21 + 2;
        assert_eq!(fr.depth_raw(3, 2) as u32, (units + 2) / 5);
    }
    assert_eq!(frames[0].log_time, 1_305_031_102_175_304_000);
    let mut cam = ReplayCamera::open(&ReplaySource {
        path: out.clone(),
        pace: Pace::Lockstep,
    })
    .unwrap();
    let mut header = cam.format();
    let mut payload = vec![0u8; header.layout().len()];
    cam.capture(1, 0.0, &mut header, &mut payload).unwrap();
    assert_eq!(payload, frames[1].payload);
}

#[test]
fn a_malformed_line_names_its_file_and_line() {
    let d = dataset("bad");
    let list = d.0.join("depth.txt");
    let mut text = std::fs::read_to_string(&list).unwrap();
    text.push_str("1305031102.3 depth/a.png extra\n");
    std::fs::write(&list, &text).unwrap();
    let e = import_tum(&d.0, &d.0.join("x.mcap"), &options())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("depth.txt:7:") && e.contains("expected 'timestamp filename'"),
        "{e}"
    );
    let e = parse_list(Path::new("rgb.txt"), "# c\n13x5.1 rgb/a.png\n").unwrap_err();
    assert!(
        e.to_string().starts_with("rgb.txt:2: timestamp '13x5.1'"),
        "{e}"
    );
}

#[test]
fn missing_images_and_wrong_depth_formats_are_named() {
    let d = dataset("img");
    // An 8-bit image where a 16-bit depth PNG belongs.
    let first_depth = d.0.join("depth/1305031102.160407.png");
    colour(0).save(&first_depth).unwrap();
    let e = import_tum(&d.0, &d.0.join("x.mcap"), &options())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("1305031102.160407.png") && e.contains("16-bit grayscale"),
        "{e}"
    );
    std::fs::remove_file(&first_depth).unwrap();
    let e = import_tum(&d.0, &d.0.join("x.mcap"), &options())
        .unwrap_err()
        .to_string();
    assert!(e.contains("1305031102.160407.png"), "{e}");
    let e = import_tum(
        Path::new("/nonexistent/tum"),
        &d.0.join("x.mcap"),
        &options(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/tum/rgb.txt"), "{e}");
}

#[test]
fn association_is_greedy_closest_first_and_one_to_one() {
    let e = |t: u64| TumEntry {
        t_ns: t * 1_000_000,
        file: PathBuf::new(),
    };
    let rgb = [e(100), e(110), e(200)];
    let depth = [e(108), e(250), e(111)];
    // 110-111 (1 ms) first, then 100-108 (8 ms); 200 has nothing within 20 ms.
    assert_eq!(associate(&rgb, &depth, 20_000_000), vec![(0, 0), (1, 2)]);
    assert_eq!(associate(&rgb, &depth, 0), vec![]);
}

#[test]
fn timestamps_and_intrinsics_parse_exactly() {
    assert_eq!(
        parse_timestamp("1305031102.175304"),
        Some(1_305_031_102_175_304_000)
    );
    assert_eq!(parse_timestamp("12"), Some(12_000_000_000));
    for bad in ["", ".5", "1.2.3", "-1", "1e9", "1.0000000001"] {
        assert_eq!(parse_timestamp(bad), None, "{bad}");
    }
    let dir = Path::new("/data/plain");
    assert_eq!(Intrinsics::parse("auto", dir).unwrap(), Intrinsics::DEFAULT);
    assert_eq!(Intrinsics::parse("fr3", dir).unwrap(), Intrinsics::FR3);
    assert_eq!(
        Intrinsics::parse("500,501,320,240", dir).unwrap(),
        Intrinsics {
            fx: 500.0,
            fy: 501.0,
            cx: 320.0,
            cy: 240.0
        }
    );
    for bad in ["fr4", "1,2,3", "0,1,2,3", "a,b,c,d"] {
        let e = Intrinsics::parse(bad, dir).unwrap_err().to_string();
        assert!(e.contains(bad), "{e}");
    }
}

/// Cases for the fuzz tests below: `PROPTEST_CASES` when set (`scripts/fuzz`), else `default`.
fn fuzz_cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A text mutation of a TUM list: a token replaced by an odd one, a line dropped or doubled,
/// bytes cut.
#[derive(Clone, Debug)]
enum ListEdit {
    Token(f64, f64, &'static str),
    Drop(f64),
    Double(f64),
    Cut(f64),
}

const TOKENS: &[&str] = &[
    "",
    "#",
    "-1",
    "1e308",
    "nan",
    "inf",
    "0",
    "18446744073709.551615",
    "99999999999999999999",
    "1305031102.",
    ".5",
    "1305031102.1752.5",
    "rgb/../../etc/passwd",
    "rgb/missing.png",
    "é",
    "depth/1305031102.160407.png",
    "\t",
    "1 2 3",
];

fn list_edit() -> impl proptest::strategy::Strategy<Value = ListEdit> {
    use proptest::prelude::*;
    let at = 0.0f64..1.0;
    prop_oneof![
        3 => (at.clone(), at.clone(), proptest::sample::select(TOKENS))
            .prop_map(|(a, b, t)| ListEdit::Token(a, b, t)),
        1 => at.clone().prop_map(ListEdit::Drop),
        1 => at.clone().prop_map(ListEdit::Double),
        1 => at.prop_map(ListEdit::Cut),
    ]
}

fn edit_list(text: &str, e: &ListEdit) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        lines.push(String::new());
    }
    let pick = |f: f64, n: usize| ((n.saturating_sub(1)) as f64 * f) as usize;
    let n = lines.len();
    match e {
        ListEdit::Token(a, b, t) => {
            let line = &mut lines[pick(*a, n)];
            let mut words: Vec<String> = line.split(' ').map(str::to_string).collect();
            let w = pick(*b, words.len());
            words[w] = t.to_string();
            *line = words.join(" ");
        }
        ListEdit::Drop(a) => {
            lines.remove(pick(*a, n));
        }
        ListEdit::Double(a) => {
            let i = pick(*a, n);
            lines.insert(i, lines[i].clone());
        }
        ListEdit::Cut(a) => {
            let joined = lines.join("\n");
            let mut cut = (joined.len() as f64 * a) as usize;
            while !joined.is_char_boundary(cut) {
                cut -= 1;
            }
            return joined[..cut].to_string();
        }
    }
    lines.join("\n") + "\n"
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(fuzz_cases(48)))]

    /// Mutated list files and image bytes of a real TUM folder: the import writes a recording
    /// that opens, or fails with one line naming the file, never a panic.
    #[test]
    fn fuzz_mutated_tum_folders_import_or_fail_cleanly(
        rgb_edits in proptest::collection::vec(list_edit(), 0..3),
        depth_edits in proptest::collection::vec(list_edit(), 0..3),
        image in 0usize..7,
        at in 0.0f64..1.0,
        value in proptest::prelude::any::<u8>(),
        tag in proptest::prelude::any::<u32>(),
    ) {
        let d = dataset(&format!("fuzz{tag}"));
        for (name, edits) in [("rgb.txt", &rgb_edits), ("depth.txt", &depth_edits)] {
            let path = d.0.join(name);
            let mut text = std::fs::read_to_string(&path).unwrap();
            for e in edits {
                text = edit_list(&text, e);
            }
            std::fs::write(&path, text).unwrap();
        }
        // One image byte overwritten (6 means none).
        let images: Vec<PathBuf> = ["rgb", "depth"]
            .iter()
            .flat_map(|sub| std::fs::read_dir(d.0.join(sub)).unwrap().map(|e| e.unwrap().path()))
            .collect();
        if let Some(path) = images.get(image) {
            let mut bytes = std::fs::read(path).unwrap();
            let i = ((bytes.len() - 1) as f64 * at) as usize;
            bytes[i] = value;
            std::fs::write(path, bytes).unwrap();
        }
        let out = d.0.join("out.mcap");
        match import_tum(&d.0, &out, &options()) {
            Ok(s) => {
                let info = read_info(&out).unwrap();
                proptest::prop_assert_eq!(info.count(topics::FRAME), s.frames as u64);
            }
            Err(e) => {
                let line = e.to_string();
                proptest::prop_assert!(!line.contains('\n'), "{}", line);
                proptest::prop_assert!(line.contains(&d.0.display().to_string()), "{}", line);
            }
        }
    }
}
