//! Comparison with scikit-image's own `blob_log`: images and outputs under
//! `common/tests/fixtures/blobs/`, made once by `make_fixtures.py` with scikit-image 0.26.0
//! (scipy 1.17.1, numpy 2.4.6; the versions are recorded in the JSON).

use super::exact::ScaleKernels;
use super::reference::response_plane;
use super::{BlobDetector, GrayF32, LogParams, exact_blob_log, reference_blob_log};
use std::path::PathBuf;

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/blobs")
}

#[test]
fn both_detectors_reproduce_scikit_image() {
    let text =
        std::fs::read_to_string(fixture_dir().join("skimage_blob_log.json")).expect("fixture file");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("fixture JSON");
    assert_eq!(doc["skimage_version"], "0.26.0");
    let cases = doc["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 12);
    let (mut total, mut exact) = (0, 0);
    for case in cases {
        let name = case["image"].as_str().expect("image name");
        let params: LogParams = serde_json::from_value(case["params"].clone()).expect("params");
        let spec = params.clone().validate().expect("valid params");
        let img = GrayF32::load(fixture_dir().join(name)).expect("fixture image");
        let want: Vec<[f64; 3]> = serde_json::from_value(case["blobs"].clone()).expect("blobs");
        assert!(!want.is_empty(), "{name}: the fixture has blobs");
        let reference = reference_blob_log(&spec, &img);
        assert_eq!(
            exact_blob_log(&spec, &img),
            reference,
            "{name} {params:?}: exact and reference disagree"
        );
        let fast = BlobDetector::new(spec).detect(&img);
        assert_eq!(
            fast, reference,
            "{name} {params:?}: fast and reference disagree"
        );
        assert_eq!(
            reference.len(),
            want.len(),
            "{name} {params:?}: {reference:?} vs scikit-image {want:?}"
        );
        for [row, col, sigma] in &want {
            let m = reference.iter().find(|b| {
                (f64::from(b.y) - row).abs() <= 1.0
                    && (f64::from(b.x) - col).abs() <= 1.0
                    && (f64::from(b.sigma) - sigma).abs() <= 1e-5 * sigma
            });
            let m = m.unwrap_or_else(|| {
                panic!("{name} {params:?}: no blob at ({row}, {col}, {sigma}): {reference:?}")
            });
            total += 1;
            if f64::from(m.y) == *row && f64::from(m.x) == *col {
                exact += 1;
                continue;
            }
            // Off by a pixel only at ties: two pixels whose responses are equal up to rounding
            // (the image here is f32, scikit-image's f64), e.g. across a symmetry axis.
            let plane = response_plane(&img, &ScaleKernels::new(*sigma));
            let w = img.width() as usize;
            let ours = plane[m.y as usize * w + m.x as usize];
            let theirs = plane[*row as usize * w + *col as usize];
            assert!(
                (ours - theirs).abs() <= 1e-6 * ours.abs(),
                "{name}: {m:?} vs ({row}, {col}): {ours} vs {theirs}"
            );
        }
    }
    // Measured: 64 of 65 at exactly scikit-image's pixel, the other one at a tie.
    assert!(
        exact + 1 >= total,
        "{exact} of {total} blobs at exactly scikit-image's pixel"
    );
}
