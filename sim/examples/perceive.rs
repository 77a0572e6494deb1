//! Scratch: renders a world at pans and prints perceived blobs against the truth.
use imsl_common::msg::{FeatureSet, FrameRef};
use imsl_common::perception::features::{FeatureExtractor, FeatureParams};
use imsl_sim::truth::{features_in_view, visible_fraction};
use imsl_sim::world::Scene;
use imsl_sim::{World, render_frame};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let world = World::from_arg(&args[0]).unwrap_or_else(|e| panic!("{e}"));
    let lo: f64 = args[1].parse().unwrap();
    let hi: f64 = args[2].parse().unwrap();
    let step: f64 = args[3].parse().unwrap();
    let seeds: u64 = args.get(4).map_or(1, |s| s.parse().unwrap());
    let mut p = FeatureParams::default();
    p.border_px = world.border_px();
    let mut ex = FeatureExtractor::new(p.validate().unwrap());
    let Scene::Room { balls } = world.scene() else { return };
    let mut th = lo;
    while th <= hi + 1e-9 {
        let pose = world.camera_pose(th);
        let truth = features_in_view(&world, th);
        let fr: Vec<String> = (0..balls.len()).map(|i| format!("{:.2}", visible_fraction(balls, i, &pose.origin()))).collect();
        let mut counts = std::collections::BTreeMap::new();
        let mut example = String::new();
        for seed in 0..seeds {
            let (h, payload) = render_frame(&world, th, seed, seed * 7 + 1);
            let mut out = FeatureSet::default();
            ex.extract(&FrameRef::new(&h, &payload), &mut out).unwrap();
            // Match each blob to the nearest projected ball centre.
            let mut seen: Vec<String> = out
                .features()
                .iter()
                .map(|f| {
                    let best = balls
                        .iter()
                        .enumerate()
                        .filter_map(|(i, b)| {
                            let uv = pose.project(&world.camera(), &b.position)?;
                            Some((i, (uv.x - f.x as f64).hypot(uv.y - f.y as f64)))
                        })
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .unwrap();
                    if seed == 0 {
                        example += &format!(" [b{} d{:.1} s{:.1} z{:.2}]", best.0, best.1, f.sigma, f.xyz[2]);
                    }
                    format!("{}", best.0)
                })
                .collect();
            seen.sort();
            *counts.entry(seen.join(",")).or_insert(0) += 1;
        }
        println!("pan {th:+.3} truth {truth:?} frac [{}] perceived {counts:?}{example}", fr.join(" "));
        th += step;
    }
}
