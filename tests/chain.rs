//! End-to-end tests of the perception chain in-process: rendered frames through LoG blobs and
//! Hough-scored aspects discover exactly the simulator's aspects (ground truth is used only to
//! check the result).

use imsl_services::report::finish::RunResult;
use imsl_services::run::config::LoopArgs;
use imsl_services::run::config::RunSpec;
use imsl_services::run::inproc::run_inproc;
use imsl_services::run::mode::Mode;
use rayon::prelude::*;

fn args(world: &str, actions: u64) -> LoopArgs {
    LoopArgs {
        world: world.to_string(),
        max_actions: actions,
        ..LoopArgs::default()
    }
}

fn run(args: &LoopArgs, strategy: &str, seed: u64) -> RunResult {
    let spec = RunSpec::from_args(
        args,
        format!("chain-{seed}"),
        strategy,
        seed,
        Mode::Inproc,
        "sim",
        "sim",
    )
    .expect("spec");
    run_inproc(&spec.validate().expect("valid run"), &mut |_| {}).expect("run")
}

/// The learned aspects' map onto the true ones is a bijection.
fn assert_one_to_one(result: &RunResult, n_true: usize, label: &str) {
    let map = result.monitor.aspect_map();
    let mut seen = vec![false; n_true];
    for learned in 0..result.bank.len() {
        let t = map
            .map(learned)
            .unwrap_or_else(|| panic!("{label}: aspect {learned} never seen"));
        assert!(
            !seen[t],
            "{label}: two learned aspects map onto true aspect {t}"
        );
        seen[t] = true;
    }
    assert!(
        seen.iter().all(|s| *s),
        "{label}: a true aspect was not learned: {seen:?}"
    );
}

#[test]
fn random_exploration_of_the_room_finds_exactly_its_six_aspects() {
    let a = args("room", 250);
    let results: Vec<(u64, usize)> = (0..10u64)
        .into_par_iter()
        .map(|seed| {
            let r = run(&a, "random", seed);
            assert_one_to_one(&r, 6, &format!("seed {seed}"));
            (seed, r.bank.len())
        })
        .collect();
    for (seed, n) in results {
        assert_eq!(n, 6, "seed {seed} discovered {n} aspects");
    }
}

#[test]
fn the_turntable_without_noise_finds_exactly_its_faces_and_face_pairs() {
    let quiet = imsl_sim::world::TURNTABLE_TOML.replace("enabled = true", "enabled = false");
    assert_ne!(
        quiet,
        imsl_sim::world::TURNTABLE_TOML,
        "the built-in turntable has noise on"
    );
    let dir = std::env::temp_dir().join(format!("imsl-chain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("quiet.toml");
    std::fs::write(&path, quiet).unwrap();
    let clean = run(&args(path.to_str().unwrap(), 200), "random", 3);
    assert_eq!(clean.bank.len(), 8, "faces and face pairs of the cube");
    assert_one_to_one(&clean, 8, "turntable without noise");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The noisy turntable: distractors present in occasional episodes (`noise.distractors`) and
/// lighting changes. A novel constellation must be seen `confirm_views` times to become an
/// aspect, so the extra aspects are the views as they look against each background the run
/// showed: each distractor subset present during the run can add the 8 views, and lighting a
/// darker variant of each view (a low-contrast marker lost). Measured after 300 random actions,
/// seeds 0-3: 9, 20, 17, 18 aspects with 0, 2, 1, 2 distractor subsets shown (26-38 with the
/// former per-frame flicker, 141 when every novel view became an aspect; the paper's real
/// turntable found 18-31). The test fails if a true aspect is missed, or if more aspects appear
/// than the backgrounds shown explain (`8 (1 + subsets) + 8`), which one-off noisy views
/// confirmed as aspects would cause.
#[test]
fn the_noisy_turntable_learns_its_faces_and_few_spurious_aspects() {
    let n_actions = 300;
    let a = args("turntable", n_actions);
    let world = imsl_sim::World::from_arg("turntable").expect("built-in turntable");
    let renderer = imsl_sim::Renderer::new(&world);
    let results: Vec<(u64, usize, Vec<bool>, usize)> = (0..4u64)
        .into_par_iter()
        .map(|seed| {
            let r = run(&a, "random", seed);
            let map = r.monitor.aspect_map();
            let mut seen = vec![false; 8];
            for learned in 0..r.bank.len() {
                if let Some(t) = map.map(learned) {
                    seen[t] = true;
                }
            }
            // The distinct non-empty distractor subsets of the frames the run saw.
            let mut subsets: Vec<Vec<bool>> = (0..=n_actions)
                .map(|k| renderer.conditions(seed, k).distractors)
                .filter(|d| d.iter().any(|&x| x))
                .collect();
            subsets.sort();
            subsets.dedup();
            (seed, r.bank.len(), seen, subsets.len())
        })
        .collect();
    let counts: Vec<(usize, usize)> = results.iter().map(|r| (r.1, r.3)).collect();
    for (seed, n, seen, subsets) in &results {
        let bound = 8 * (1 + subsets) + 8;
        assert!(
            (8..=bound).contains(n),
            "seed {seed}: {n} aspects with {subsets} distractor subsets shown \
             (all seeds, aspects and subsets: {counts:?})"
        );
        assert!(
            seen.iter().all(|s| *s),
            "seed {seed}: a true aspect was not learned: {seen:?}"
        );
    }
}
